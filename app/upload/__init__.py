"""``flyby upload``: send a .plan's mission, geofence and rally points to a MAVLink vehicle and
read them back at the precision the vehicle stores them.

``link`` speaks the mission protocol (and waits for a starting vehicle), ``storage`` knows what
ArduPilot and PX4 keep of each item, ``fence`` builds and fits the geofence, ``session`` runs one
upload.
"""

from app.upload.link import UploadError
from app.upload.session import UploadReport, upload_plan

__all__ = ["UploadError", "UploadReport", "upload_plan"]
