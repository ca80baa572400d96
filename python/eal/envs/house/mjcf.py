"""The MJCF (MuJoCo XML) of a generated house: floors, walls, furniture, objects, lights, and
the agent's camera. Objects are bodies named ``obj<k>`` so that the segmentation pass can map
each visible geom back to its object."""

from __future__ import annotations

from xml.sax.saxutils import quoteattr

from eal.envs.house.catalog import Geom
from eal.envs.house.generator import WALL_H, House

__all__ = ["house_xml"]


def _f(values) -> str:
    return " ".join(f"{float(v):.5g}" for v in values)


def _geom(g: Geom, extra: str = "") -> str:
    euler = f' euler="{_f(g.euler)}"' if any(g.euler) else ""
    return (f'<geom type="{g.kind}" size="{_f(g.size)}" pos="{_f(g.pos)}"{euler} '
            f'rgba="{_f(g.rgba)}"{extra}/>')


def house_xml(house: House, width: int, height: int, fovy_deg: float) -> str:
    """The scene of ``house`` for an offscreen buffer of ``width`` x ``height`` pixels."""
    assets, world = [], []
    for k, room in enumerate(house.rooms):
        (r1, r2), pattern = room.floor_rgb, room.floor_pattern
        if pattern == "flat":
            tex = f'builtin="flat" rgb1="{_f(r1)}" mark="random" random="0.08" markrgb="{_f(r2)}"'
        else:
            tex = f'builtin="{pattern}" rgb1="{_f(r1)}" rgb2="{_f(r2)}"'
        assets.append(f'<texture name="floor{k}" type="2d" {tex} width="128" height="128"/>')
        x0, y0, x1, y1 = room.rect
        sx, sy = (x1 - x0) / 2, (y1 - y0) / 2
        assets.append(f'<material name="floor{k}" texture="floor{k}" '
                      f'texrepeat="{_f((sx, sy))}" specular="0.1"/>')
        world.append(f'<geom type="box" size="{_f((sx, sy, 0.01))}" '
                     f'pos="{_f((x0 + sx, y0 + sy, -0.01))}" material="floor{k}"/>')
    wall_rgb = house.rooms[0].wall_rgb
    assets.append(f'<texture name="wall" type="2d" builtin="flat" rgb1="{_f(wall_rgb)}" '
                  f'mark="random" random="0.03" markrgb="{_f([c * 0.9 for c in wall_rgb])}" '
                  'width="64" height="64"/>')
    assets.append('<material name="wall" texture="wall" texrepeat="3 3" specular="0.05"/>')
    for x0, y0, x1, y1 in house.walls:
        if x1 - x0 <= 0 or y1 - y0 <= 0:
            continue
        world.append(f'<geom type="box" size="{_f(((x1 - x0) / 2, (y1 - y0) / 2, WALL_H / 2))}" '
                     f'pos="{_f(((x0 + x1) / 2, (y0 + y1) / 2, WALL_H / 2))}" material="wall"/>')
    size_x, size_y = house.size
    world.append(f'<geom type="box" size="{_f((size_x / 2, size_y / 2, 0.01))}" '
                 f'pos="{_f((size_x / 2, size_y / 2, WALL_H + 0.01))}" rgba="0.93 0.93 0.9 1"/>')
    for k, (piece, (cx, cy), yaw) in enumerate(house.furniture):
        world.append(f'<body name="furniture{k}" pos="{_f((cx, cy, 0))}" euler="0 0 {yaw:.5g}">')
        world.extend(_geom(g) for g in piece.geoms)
        world.append("</body>")
    for k, obj in enumerate(house.objects):
        world.append(f'<body name="obj{k}" pos="{_f(obj.pos)}" euler="0 0 {obj.yaw_deg:.5g}">')
        world.extend(_geom(g) for g in obj.geoms)
        world.append("</body>")
    for k, (pos, rgb) in enumerate(house.lights[:3]):
        world.append(f'<light name="light{k}" pos="{_f(pos)}" dir="0 0 -1" directional="false" '
                     f'diffuse="{_f([c * 0.45 for c in rgb])}" attenuation="1 0.05 0.02" '
                     'castshadow="false"/>')
    world.append('<light name="sun" pos="0 0 5" dir="0.3 0.2 -1" directional="true" '
                 'diffuse="0.35 0.35 0.33" castshadow="false"/>')
    world.append(f'<camera name="agent" pos="0 0 1" fovy="{fovy_deg:.6g}"/>')
    amb = house.ambient
    return f"""<mujoco model={quoteattr(f"eal-house-{house.seed}")}>
  <visual>
    <global offwidth="{width}" offheight="{height}" fovy="{fovy_deg:.6g}"/>
    <quality shadowsize="0" offsamples="0"/>
    <headlight ambient="{_f((amb, amb, amb))}" diffuse="0.25 0.25 0.25" specular="0 0 0"/>
    <map znear="0.02" zfar="40"/>
  </visual>
  <asset>
    {"".join(assets)}
  </asset>
  <worldbody>
    {"".join(world)}
  </worldbody>
</mujoco>"""
