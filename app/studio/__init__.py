"""The studio: a viser web app over the planner (DESIGN §9).

One module per concern: :mod:`~app.studio.server` wires the session; :mod:`~app.studio.state`
holds the editing state; :mod:`~app.studio.scene` and :mod:`~app.studio.views` draw the scene
and the start/end/key views; :mod:`~app.studio.overlays` the planned paths and the field;
:mod:`~app.studio.preview` the flight preview (its picture is :mod:`planner.shots.picture`);
:mod:`~app.studio.panels` the side panels; :mod:`~app.studio.plan` the planning worker;
:mod:`~app.studio.autosave` and :mod:`~app.studio.notify` persistence and messages.
"""
