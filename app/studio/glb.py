"""Unlit glTF meshes: the studio's light baked into vertex colours on the server.

In software WebGL (no GPU) a lit, physically based material is the costliest thing on the page:
a large fragment shader run for every pixel of every frame, compiled on first use. The studio's
light never moves (a sky dome and a sun from the south-west), so each vertex's colour under it
is worked out here once, as three.js would light a rough, non-metallic surface (Lambert diffuse
in linear colour), and the browser draws plain colours (glTF ``KHR_materials_unlit``, a
MeshBasicMaterial in three.js).
"""

from __future__ import annotations

import json
import struct

import numpy as np

SKY_LINEAR = np.array([1.0, 1.0, 1.0])  # the sky's colour, linear
BOUNCE_LINEAR = np.array([0.305, 0.305, 0.262])  # light bounced off the ground (sRGB 150, 150, 140)
SKY_INTENSITY = 1.6
SUN = np.array([-0.5, -0.7, 1.0]) / np.linalg.norm([-0.5, -0.7, 1.0])  # towards the sun
SUN_INTENSITY = 1.4

_FLOAT, _UINT, _UBYTE = 5126, 5125, 5121  # glTF component types
_ARRAY, _INDICES = 34962, 34963  # glTF buffer view targets


def srgb_to_linear(rgb: np.ndarray) -> np.ndarray:
    """sRGB colours (0..255) as linear intensities (0..1)."""
    c = np.asarray(rgb, float) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def irradiance(normals: np.ndarray) -> np.ndarray:
    """(N, 3) light falling on surfaces facing ``normals``: sky dome (hemisphere) plus sun."""
    n = np.asarray(normals, float).reshape(-1, 3)
    up = 0.5 * n[:, 2:3] + 0.5
    sky = (BOUNCE_LINEAR + up * (SKY_LINEAR - BOUNCE_LINEAR)) * SKY_INTENSITY
    return sky + SUN_INTENSITY * np.clip(n @ SUN, 0.0, None)[:, None]


def lit_colours(rgb, normals: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 linear vertex colours of sRGB albedo ``rgb`` (one colour or one per vertex)
    under the studio's light: albedo / pi times the irradiance (three.js's Lambert term)."""
    linear = srgb_to_linear(rgb).reshape(-1, 3) * irradiance(normals) / np.pi
    return np.round(np.clip(linear, 0.0, 1.0) * 255).astype(np.uint8)


def unlit_glb(vertices: np.ndarray, faces: np.ndarray, colours: np.ndarray) -> bytes:
    """A binary glTF of one triangle mesh drawn in its vertex colours (linear uint8 RGB), unlit."""
    v = np.ascontiguousarray(vertices, np.float32).reshape(-1, 3)
    f = np.ascontiguousarray(faces, np.uint32).reshape(-1)
    c = np.ascontiguousarray(colours, np.uint8).reshape(-1, 3)
    c4 = np.zeros((len(c), 4), np.uint8)  # glTF wants vertex attributes 4-byte aligned
    c4[:, :3] = c
    blobs = [f.tobytes(), v.tobytes(), c4.tobytes()]
    offsets = np.cumsum([0] + [len(b) for b in blobs[:-1]]).tolist()
    lo, hi = (v.min(axis=0), v.max(axis=0)) if len(v) else (np.zeros(3), np.zeros(3))
    doc = {
        "asset": {"version": "2.0", "generator": "Flyby Studio"},
        "extensionsUsed": ["KHR_materials_unlit"],
        "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 1, "COLOR_0": 2}, "indices": 0,
                                    "material": 0}]}],
        "materials": [{"pbrMetallicRoughness": {"baseColorFactor": [1, 1, 1, 1], "metallicFactor": 0.0,
                                                "roughnessFactor": 1.0},
                       "extensions": {"KHR_materials_unlit": {}}}],
        "buffers": [{"byteLength": sum(len(b) for b in blobs)}],
        "bufferViews": [{"buffer": 0, "byteOffset": offsets[0], "byteLength": len(blobs[0]), "target": _INDICES},
                        {"buffer": 0, "byteOffset": offsets[1], "byteLength": len(blobs[1]), "target": _ARRAY},
                        {"buffer": 0, "byteOffset": offsets[2], "byteLength": len(blobs[2]), "target": _ARRAY,
                         "byteStride": 4}],
        "accessors": [{"bufferView": 0, "componentType": _UINT, "count": len(f), "type": "SCALAR"},
                      {"bufferView": 1, "componentType": _FLOAT, "count": len(v), "type": "VEC3",
                       "min": lo.tolist(), "max": hi.tolist()},
                      {"bufferView": 2, "componentType": _UBYTE, "normalized": True, "count": len(c),
                       "type": "VEC3"}],
    }
    text = json.dumps(doc, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    binary = b"".join(blobs)
    binary += b"\0" * (-len(binary) % 4)
    return (struct.pack("<4sII", b"glTF", 2, 28 + len(text) + len(binary))
            + struct.pack("<I4s", len(text), b"JSON") + text
            + struct.pack("<I4s", len(binary), b"BIN\0") + binary)
