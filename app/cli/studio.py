"""``flyby studio [SCENE] [--host H] [--port P]``: the browser studio (also what bare ``flyby`` runs)."""

from __future__ import annotations

import argparse


def register(p: argparse.ArgumentParser) -> None:
    p.description = ("Start Flyby Studio: open the printed URL in a browser. Without SCENE, the last "
                     "project is restored, or the default sample scene opens.")
    p.add_argument("scene", nargs="?", metavar="SCENE",
                   help="scene file to open (GeoJSON, .osm/.osm.pbf or CityJSON)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default 127.0.0.1; anything else is reachable by others)")
    p.add_argument("--port", type=int, default=8080, help="port to listen on (default 8080)")
    p.set_defaults(handler=_run)


def _run(args: argparse.Namespace) -> int:
    from app.studio.server import run  # viser loads only when the studio starts

    return run(args.scene, args.host, args.port)
