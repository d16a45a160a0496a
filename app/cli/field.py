"""``flyby field SCENE --landmark NAME``: compute one landmark's view quality field (paper §4.1).

Writes ``field.npz`` (``points_m`` (N,3) voxel centres of the viewing space S(m) and ``quality``
(N,) in [0, 1]) and ``field.png``, horizontal slices of the field at four altitudes, north up,
with the footprints drawn and a colour bar, so a person can see where the good views are.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from planner import RequestError


def register(p: argparse.ArgumentParser) -> None:
    p.description = ("Compute the view quality field of one landmark and write "
                     "DIR/field.npz (points_m, quality) and DIR/field.png (slices).")
    p.add_argument("scene", metavar="SCENE", help="a .geojson, .city.json, .osm or .osm.pbf file")
    p.add_argument("--landmark", required=True, metavar="NAME", help="the landmark's name")
    p.add_argument("--out", default=".", metavar="DIR", help="output folder (default: current folder)")
    p.add_argument("--voxel", type=float, metavar="M", help="voxel edge in metres (default: automatic)")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    import cv2
    import numpy as np

    from app.cli.field_picture import field_picture
    from planner import compute_field
    from planner.io import load_scene  # the readers pull in pyosmium and pyproj: load them only here

    if args.voxel is not None and not args.voxel > 0:
        raise RequestError(f"--voxel must be a positive number of metres, not {args.voxel:g}")
    scene = load_scene(args.scene)
    scene.landmark(args.landmark)
    start = time.perf_counter()
    field = compute_field(scene, args.landmark, voxel_m=args.voxel)
    took = time.perf_counter() - start
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    np.savez(out / "field.npz", points_m=field.points(), quality=field.values())
    if not cv2.imwrite(str(out / "field.png"), field_picture(scene, field)):
        raise RequestError(f"could not write {out / 'field.png'}")
    print(f"{args.landmark}: {int(field.inside.sum())} voxels of {field.voxel_m:g} m "
          f"(max viewing distance {field.max_distance_m:.0f} m) in {took:.2f} s")
    print(f"wrote {out / 'field.npz'} and {out / 'field.png'}")
    return 0

