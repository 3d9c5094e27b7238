"""The rendered library's studio: a procedural room around the person.

A floor, four walls and two lights added to a model before it is compiled, with
every floor and wall material the library draws from (textures built in code, no
downloaded asset); :func:`add_studio` adds them, :func:`strip_scene` first removes
a model's own floor and lights. The library picks a floor and a wall material per
image by changing ``geom_matid`` of the compiled model.
"""

from __future__ import annotations

# MuJoCo reads MUJOCO_GL once, when it is first imported: choose it first (see _gl).
from humanoid_pose import _gl  # noqa: F401

# isort: split
import threading

import mujoco
import numpy as np

__all__ = [
    "FLOOR_GEOM",
    "LIGHTS",
    "ROOM_HALF",
    "STUDIO_GROUP",
    "WALL_GEOMS",
    "add_studio",
    "floor_materials",
    "strip_scene",
    "wall_materials",
]

STUDIO_GROUP = 3  # Geom group of the floor and walls (bodies use groups 0-2).
ROOM_HALF = 40.0  # Half the side of the square room [m]: beyond the farthest camera.
FLOOR_GEOM = "lib_floor"  # Name of the floor geom.
WALL_GEOMS = tuple(f"lib_wall{i}" for i in range(4))  # Names of the four wall geoms.
LIGHTS = ("lib_key", "lib_fill")  # Names of the two directional lights.
_WALL_HEIGHT = 60.0  # [m], tall enough to fill the view behind small, distant people.
_TEX = 256  # Procedural texture size [px].
_FLOOR_GRID = 10.0  # Spacing of the floor plane's render grid [m]; a fine grid costs fill time.


def floor_materials(n: int) -> list[str]:
    """Names of the first ``n`` floor materials :func:`add_studio` adds."""
    return [f"lib_floor{i}" for i in range(n)]


def wall_materials(n: int) -> list[str]:
    """Names of the first ``n`` wall materials :func:`add_studio` adds."""
    return [f"lib_wall{i}" for i in range(n)]


def _smooth_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """Value noise in [0, 1] of shape (size, size): bilinear upsampling of a random grid."""
    import cv2  # OpenCV is heavy: imported only where the studio textures are built.

    grid = rng.random((cells + 1, cells + 1)).astype(np.float32)
    return cv2.resize(grid, (size, size), interpolation=cv2.INTER_CUBIC).clip(0, 1)


def _texture_images() -> tuple[list[tuple[np.ndarray, float]], list[tuple[np.ndarray, float]]]:
    """Procedural floor and wall textures as (RGB uint8 image, metres per repeat)."""
    rng = np.random.default_rng(7)
    n = _TEX
    yy, xx = np.mgrid[0:n, 0:n] / n

    def img(rgb: np.ndarray) -> np.ndarray:
        return (np.clip(rgb, 0, 1) * 255).astype(np.uint8)

    def tint(a, b, t):
        return (
            np.asarray(a)[None, None] * (1 - t[..., None])
            + np.asarray(b)[None, None] * t[..., None]
        )

    floors = []
    checker = ((xx * 4).astype(int) + (yy * 4).astype(int)) % 2
    floors.append((img(tint([0.62, 0.6, 0.56], [0.5, 0.48, 0.45], checker.astype(float))), 2.0))
    # Wooden planks: stripes along x with grain noise and offset joints.
    plank = (yy * 6).astype(int)
    grain = _smooth_noise(rng, n, 48) * 0.5 + 0.5 * np.sin(yy * 240 + 6 * _smooth_noise(rng, n, 6))
    joint = ((xx + 0.37 * plank) % 1.0 < 0.01) | ((yy * 6) % 1.0 < 0.03)
    wood = tint([0.55, 0.36, 0.2], [0.72, 0.52, 0.32], grain) * np.where(joint, 0.6, 1.0)[..., None]
    floors.append((img(wood), 3.0))
    # Carpet: fine speckle.
    speck = rng.random((n, n))
    floors.append((img(tint([0.35, 0.12, 0.12], [0.5, 0.2, 0.2], speck)), 1.0))
    # Tiles: pale squares with grout.
    grout = ((xx * 8) % 1.0 < 0.06) | ((yy * 8) % 1.0 < 0.06)
    tiles = tint([0.9, 0.88, 0.82], [0.8, 0.78, 0.72], _smooth_noise(rng, n, 8))
    floors.append((img(np.where(grout[..., None], 0.55, tiles)), 2.4))
    # Grass: green value noise at two scales.
    grass = 0.6 * _smooth_noise(rng, n, 64) + 0.4 * _smooth_noise(rng, n, 8)
    floors.append((img(tint([0.18, 0.36, 0.12], [0.38, 0.6, 0.22], grass)), 4.0))
    # Concrete.
    conc = 0.7 * _smooth_noise(rng, n, 24) + 0.3 * rng.random((n, n))
    floors.append((img(tint([0.48, 0.48, 0.47], [0.66, 0.66, 0.64], conc)), 3.0))
    # Yoga mat blue checker.
    floors.append((img(tint([0.2, 0.3, 0.5], [0.25, 0.38, 0.6], checker.astype(float))), 1.5))
    # Sand.
    sand = 0.5 * _smooth_noise(rng, n, 16) + 0.5 * rng.random((n, n))
    floors.append((img(tint([0.76, 0.66, 0.48], [0.88, 0.8, 0.62], sand)), 3.0))

    walls = []
    walls.append((img(tint([0.85, 0.85, 0.82], [0.92, 0.92, 0.9], _smooth_noise(rng, n, 4))), 8.0))
    walls.append((img(tint([0.95, 0.95, 0.97], [0.55, 0.7, 0.9], yy)), _WALL_HEIGHT))
    # Bricks.
    row = (yy * 8).astype(int)
    mortar = ((yy * 8) % 1.0 < 0.08) | (((xx * 4) + 0.5 * (row % 2)) % 1.0 < 0.04)
    brick = tint([0.55, 0.25, 0.18], [0.68, 0.35, 0.25], _smooth_noise(rng, n, 32))
    walls.append((img(np.where(mortar[..., None], 0.75, brick)), 2.0))
    # Wallpaper stripes.
    stripes = (np.sin(xx * 2 * np.pi * 8) > 0).astype(float)
    walls.append((img(tint([0.86, 0.8, 0.62], [0.78, 0.7, 0.5], stripes)), 2.0))
    # Foliage-like noise (an outdoor backdrop).
    leaves = 0.6 * _smooth_noise(rng, n, 40) + 0.4 * _smooth_noise(rng, n, 5)
    walls.append((img(tint([0.1, 0.25, 0.1], [0.45, 0.6, 0.3], leaves)), 10.0))
    # Dark studio backdrop.
    walls.append((img(tint([0.12, 0.12, 0.14], [0.2, 0.2, 0.22], _smooth_noise(rng, n, 3))), 20.0))
    # Large two-tone squares.
    walls.append((img(tint([0.7, 0.75, 0.8], [0.6, 0.65, 0.72], checker.astype(float))), 6.0))
    # Wood panelling.
    panel = 0.5 + 0.5 * np.sin(xx * 200 + 5 * _smooth_noise(rng, n, 5))
    walls.append((img(tint([0.45, 0.3, 0.18], [0.6, 0.42, 0.26], panel)), 3.0))
    return floors, walls


_TEXTURES = None
_TEXTURES_LOCK = threading.Lock()


def _studio_textures():
    global _TEXTURES
    with _TEXTURES_LOCK:
        if _TEXTURES is None:
            _TEXTURES = _texture_images()
    return _TEXTURES


def _add_texture(spec: mujoco.MjSpec, name: str, image: np.ndarray, metres: float) -> str:
    tex = spec.add_texture(
        name=f"{name}_tex",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        width=image.shape[1],
        height=image.shape[0],
        nchannel=3,
    )
    tex.data = np.ascontiguousarray(image).tobytes()
    mat = spec.add_material(name=name)
    textures = [""] * len(mat.textures)
    textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
    mat.textures = textures
    mat.texuniform = True
    mat.texrepeat = [1.0 / metres, 1.0 / metres]
    mat.specular = 0.1
    return name


def add_studio(spec: mujoco.MjSpec, width: int, height: int) -> tuple[int, int]:
    """Add the floor, four walls, two lights and every floor and wall material.

    Args:
        spec: The model, changed in place.
        width: Largest image width it will be rendered at [px].
        height: Largest image height [px].

    Returns:
        (number of floor materials, number of wall materials).
    """
    floors, walls = _studio_textures()
    floor_mats = [
        _add_texture(spec, name, im, m)
        for name, (im, m) in zip(floor_materials(len(floors)), floors)
    ]
    wall_mats = [
        _add_texture(spec, name, im, m) for name, (im, m) in zip(wall_materials(len(walls)), walls)
    ]
    world = spec.worldbody
    world.add_geom(
        name=FLOOR_GEOM,
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[ROOM_HALF, ROOM_HALF, _FLOOR_GRID],
        material=floor_mats[0],
        group=STUDIO_GROUP,
        contype=0,
        conaffinity=0,
    )
    for i, (cx, cy, sx, sy) in enumerate(
        [
            (ROOM_HALF, 0, 0.1, ROOM_HALF),
            (-ROOM_HALF, 0, 0.1, ROOM_HALF),
            (0, ROOM_HALF, ROOM_HALF, 0.1),
            (0, -ROOM_HALF, ROOM_HALF, 0.1),
        ]
    ):
        world.add_geom(
            name=WALL_GEOMS[i],
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=[cx, cy, _WALL_HEIGHT / 2],
            size=[sx, sy, _WALL_HEIGHT / 2],
            material=wall_mats[0],
            group=STUDIO_GROUP,
            contype=0,
            conaffinity=0,
        )
    for name in LIGHTS:
        world.add_light(
            name=name,
            type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
            dir=[0, 0, -1],
            castshadow=False,
        )
    vis = spec.visual
    vis.global_.offwidth = max(vis.global_.offwidth, width)
    vis.global_.offheight = max(vis.global_.offheight, height)
    # Clip planes scale with the model extent, which the walls would inflate to ~180 m
    # (near plane ~1 m from the lens): pin it to a person's size.
    spec.stat.extent = 2.0
    spec.stat.center = [0.0, 0.0, 0.9]
    vis.map.znear = 0.005  # x extent: near plane a centimetre from the lens.
    vis.map.zfar = 100.0  # x extent: far enough for the room's back wall.
    return len(floor_mats), len(wall_mats)


def strip_scene(spec: mujoco.MjSpec) -> None:
    """Remove a model's own floor planes and world lights (the studio brings its own)."""
    for geom in list(spec.worldbody.geoms):
        if geom.type == mujoco.mjtGeom.mjGEOM_PLANE:
            spec.delete(geom)
    for light in list(spec.worldbody.lights):
        spec.delete(light)
