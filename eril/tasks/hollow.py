"""Hollow cylinders (jars, cups, sockets, holders) from convex parts, so objects go inside.

MuJoCo collides convex geoms only, so a container is a ring of ``n_walls`` box walls (a
regular polygon, wall 0 facing the body's +x) and an optional cylinder floor. Walls may
lean outward (``top_radius > radius``): tapered cups then nest inside each other. Geoms of
one body never collide with each other, so the walls may overlap at the corners.
"""

from __future__ import annotations

import mujoco
import numpy as np

from eril.robot import panda


def add_hollow_cylinder(
    body: mujoco.MjsBody,
    prefix: str,
    radius: float,
    height: float,
    wall: float,
    floor: float = 0.0,
    top_radius: float | None = None,
    z: float = 0.0,
    n_walls: int = 16,
    rgba: tuple[float, ...] = (0.7, 0.7, 0.7, 1.0),
    mass: float | None = None,
    stand_on_floor: bool = False,
) -> list[str]:
    """Add a hollow cylinder to ``body``, standing on z = ``z``; returns its geom names.

    ``radius`` / ``top_radius``: outer radius [m] at the bottom / the rim (default: equal);
    ``wall``: wall thickness [m]; ``floor``: floor thickness [m] (0: no floor, a ring);
    ``mass``: total mass [kg], spread over the parts by volume (None: MuJoCo's density).
    ``stand_on_floor`` (free containers): the walls start 1 mm up and the floor collides as the
    square inscribed in it (the round floor is only drawn), so that the container stands on
    four box-box contacts instead of two per wall: the physics runs several times faster.
    """
    top_radius = radius if top_radius is None else top_radius
    lift = 0.001 if stand_on_floor and floor > 0 else 0.0
    z_walls, height = z + lift, height - lift
    tilt = float(np.arctan2(top_radius - radius, height))
    half_len = 0.5 * height / np.cos(tilt)
    mid_radius = 0.5 * (radius + top_radius) - 0.5 * wall
    half_width = max(radius, top_radius) * np.tan(np.pi / n_walls) + 0.5 * wall * np.tan(np.pi / n_walls)
    parts: list[tuple[str, dict]] = []
    for i in range(n_walls):
        phi = 2 * np.pi * i / n_walls
        # Lean the wall outward (about its tangent), then turn it to its place on the ring.
        quat = np.zeros(4)
        mujoco.mju_mulQuat(
            quat,
            [np.cos(phi / 2), 0, 0, np.sin(phi / 2)],
            [np.cos(tilt / 2), 0, np.sin(tilt / 2), 0],
        )
        parts.append(
            (
                f"{prefix}_wall{i}",
                dict(
                    type=mujoco.mjtGeom.mjGEOM_BOX,
                    size=[0.5 * wall, half_width, half_len],
                    pos=[mid_radius * np.cos(phi), mid_radius * np.sin(phi), z_walls + 0.5 * height],
                    quat=quat,
                ),
            )
        )
    volumes = [8 * (0.5 * wall) * half_width * half_len] * n_walls
    if floor > 0:
        floor_radius = radius - 0.5 * wall
        floor_geom = dict(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[floor_radius, 0.5 * floor, 0])
        if stand_on_floor:
            half = floor_radius / np.sqrt(2)
            parts.append((f"{prefix}_floor", dict(type=mujoco.mjtGeom.mjGEOM_BOX, size=[half, half, 0.5 * floor])))
            volumes.append(4 * half**2 * floor)
        else:
            parts.append((f"{prefix}_floor", floor_geom))
            volumes.append(np.pi * floor_radius**2 * floor)
        parts[-1][1]["pos"] = [0, 0, z + 0.5 * floor]
    names = []
    names = []
    for (name, kwargs), volume in zip(parts, volumes, strict=True):
        geom = body.add_geom(name=name, rgba=list(rgba), **kwargs)
        if mass is not None:
            geom.mass = mass * volume / sum(volumes)
        geom.contype, geom.conaffinity = panda.ENV_CONTYPE, panda.ENV_CONAFFINITY
        names.append(name)
    if stand_on_floor and floor > 0:
        disc = body.add_geom(name=f"{prefix}_floor_disc", rgba=list(rgba), pos=[0, 0, z + 0.5 * floor], **floor_geom)
        disc.contype = disc.conaffinity = 0
        disc.mass = 0.0
        names.append(disc.name)
    return names
