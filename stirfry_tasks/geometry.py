"""Cookware geometry: the wok (spherical-cap bowl with a green rim) and the spatula, as URDF fragments.

Everything is built from boxes: a box is an exact convex piece (URDF meshes would collapse to one convex
hull each, turning the bowl into a dome), cheap for PhysX, and needs no mesh files. The bowl's inner surface
is tiled by boxes tangent to the sphere; each box is 2 cm thick (more than a particle diameter) and slightly
wider than its facet, so neighbours overlap and content cannot leak through the seams or tunnel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

GREEN = (0.10, 0.75, 0.15, 1.0)
STEEL = (0.16, 0.16, 0.18, 1.0)
WOOD = (0.06, 0.06, 0.06, 1.0)  # black handles: neither content-coloured nor rim-green


@dataclass(frozen=True)
class Box:
    name: str
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float]
    size: tuple[float, float, float]
    rgba: tuple[float, float, float, float]
    collide: bool = True


@dataclass(frozen=True)
class WokGeometry:
    """Spherical-cap bowl. Wok frame: origin at the centre of the rim circle, z up, handle along +y."""

    rim_radius: float = 0.16
    depth: float = 0.09
    wall: float = 0.02
    lip_width: float = 0.016
    handle_length: float = 0.14
    mass: float = 0.5

    @property
    def sphere_radius(self) -> float:
        return (self.rim_radius**2 + self.depth**2) / (2 * self.depth)

    @property
    def sphere_centre_z(self) -> float:
        return self.sphere_radius - self.depth

    @property
    def max_polar_angle(self) -> float:
        return math.acos(self.sphere_centre_z / self.sphere_radius)

    def boxes(self, polar_step_deg: float = 12.0, facet_len: float = 0.06) -> list[Box]:
        rs, cz, t = self.sphere_radius, self.sphere_centre_z, self.wall
        th_max = self.max_polar_angle
        n_rings = max(2, math.ceil(math.degrees(th_max) / polar_step_deg))
        edges = np.linspace(0.0, th_max, n_rings + 1)
        boxes: list[Box] = []
        # Bottom: one flat square covering the first ring's polar span.
        side = 2 * rs * math.sin(edges[1]) * 1.15
        boxes.append(Box("bottom", (0.0, 0.0, cz - rs - t / 2), (0.0, 0.0, 0.0), (side, side, t), STEEL))
        for k in range(1, n_rings):
            th0, th1 = edges[k], edges[k + 1]
            th = 0.5 * (th0 + th1)
            ring_r = rs * math.sin(th)
            n_seg = max(6, math.ceil(2 * math.pi * ring_r / facet_len))
            width = 2 * (rs + t) * math.sin(th) * math.tan(math.pi / n_seg) * 1.12
            length = 2 * (rs + t) * math.tan((th1 - th0) / 2) * 1.12
            colour = STEEL
            for s in range(n_seg):
                phi = 2 * math.pi * s / n_seg
                # Outward normal of the facet; the box's local z is this normal.
                normal = np.array([math.sin(th) * math.cos(phi), math.sin(th) * math.sin(phi), -math.cos(th)])
                centre = np.array([0.0, 0.0, cz]) + (rs + t / 2) * normal
                tangent_phi = np.array([-math.sin(phi), math.cos(phi), 0.0])
                tangent_th = np.cross(normal, tangent_phi)
                rot = np.stack([tangent_phi, tangent_th, normal], axis=1)
                rpy = Rotation.from_matrix(rot).as_euler("xyz")
                boxes.append(Box(f"ring{k}_{s}", tuple(centre), tuple(rpy), (width, length, t), colour))
        # Flat green lip on the rim: what the top camera's Hough transform finds.
        n_lip = 48
        r_lip = self.rim_radius + self.lip_width / 2
        lip_w = 2 * (self.rim_radius + self.lip_width) * math.tan(math.pi / n_lip) * 1.1
        for s in range(n_lip):
            phi = 2 * math.pi * s / n_lip
            boxes.append(Box(f"lip{s}", (r_lip * math.cos(phi), r_lip * math.sin(phi), -0.004),
                             (0.0, 0.0, phi), (self.lip_width, lip_w, 0.008), GREEN))
        return boxes


@dataclass(frozen=True)
class SpatulaGeometry:
    """Flat blade + handle. Spatula frame: origin at the blade centre; handle direction given in that frame."""

    blade_width: float = 0.09
    blade_length: float = 0.09
    blade_thickness: float = 0.006
    mass: float = 0.15

    def boxes(self, handle_vector: np.ndarray) -> list[Box]:
        """handle_vector: from the blade centre to the flange, in the spatula frame."""
        d = handle_vector / np.linalg.norm(handle_vector)
        width_axis = np.array([1.0, 0.0, 0.0])
        width_axis -= d * (width_axis @ d)
        width_axis /= np.linalg.norm(width_axis)
        normal = np.cross(width_axis, d)
        blade_rot = np.stack([width_axis, d, normal], axis=1)
        blade_rpy = tuple(Rotation.from_matrix(blade_rot).as_euler("xyz"))
        start = d * self.blade_length / 2
        handle_len = float(np.linalg.norm(handle_vector)) - self.blade_length / 2
        handle_centre = start + d * handle_len / 2
        return [
            Box("blade", (0.0, 0.0, 0.0), blade_rpy, (self.blade_width, self.blade_length, self.blade_thickness), STEEL),
            Box("handle", tuple(handle_centre), blade_rpy, (0.02, handle_len, 0.015), WOOD),
        ]


def box_urdf(boxes: list[Box], indent: str = "    ") -> str:
    out = []
    for b in boxes:
        origin = f'<origin xyz="{b.xyz[0]:.6f} {b.xyz[1]:.6f} {b.xyz[2]:.6f}" rpy="{b.rpy[0]:.6f} {b.rpy[1]:.6f} {b.rpy[2]:.6f}"/>'
        geom = f'<geometry><box size="{b.size[0]:.6f} {b.size[1]:.6f} {b.size[2]:.6f}"/></geometry>'
        rgba = " ".join(f"{c:.3f}" for c in b.rgba)
        out.append(f'{indent}<visual name="{b.name}">{origin}{geom}'
                   f'<material name="{b.name}_m"><color rgba="{rgba}"/></material></visual>')
        if b.collide:
            out.append(f'{indent}<collision name="{b.name}">{origin}{geom}</collision>')
    return "\n".join(out)


@dataclass(frozen=True)
class PlateGeometry:
    """A dinner plate: a flat base and a low, flared rim (a real plate: 24 cm across, 2 cm high). Plate frame:
    origin at the centre of the base's underside, on the table, z up."""

    radius: float = 0.12          # outer radius of the rim's top edge [m]
    base_radius: float = 0.09     # the flat well [m]
    base_thickness: float = 0.008
    rim_height: float = 0.02      # the rim's top edge above the table [m]
    rim_thickness: float = 0.012  # more than a particle's diameter, so nothing tunnels through it
    segments: int = 32

    @property
    def rim_slope(self) -> float:
        """The rim's angle from the horizontal [rad]."""
        return math.atan2(self.rim_height - self.base_thickness, self.radius - self.base_radius)

    def boxes(self) -> list[Box]:
        """The well as one flat polygon of boxes and the rim as `segments` tilted boxes, overlapping at the seams."""
        white = (0.93, 0.93, 0.90, 1.0)
        # the well: three squares turned by 30 degrees, a 12-gon of inradius base_radius (their corners end under
        # the rim)
        side = 2 * self.base_radius
        boxes = [Box(f"well{k}", (0.0, 0.0, self.base_thickness / 2), (0.0, 0.0, k * math.pi / 6),
                     (side, side, self.base_thickness), white) for k in range(3)]
        slope = self.rim_slope
        run = self.radius - self.base_radius
        length = math.hypot(run, self.rim_height - self.base_thickness) * 1.1
        mid_r = self.base_radius + run / 2
        width = 2 * self.radius * math.tan(math.pi / self.segments) * 1.15
        for s in range(self.segments):
            phi = 2 * math.pi * s / self.segments
            # the box's local x runs up the rim (radially outward and up), local z is the rim's inner normal
            rot = Rotation.from_euler("yz", [-slope, phi])  # R = Rz(phi) Ry(-slope)
            centre = (np.array([mid_r * math.cos(phi), mid_r * math.sin(phi), (self.base_thickness + self.rim_height) / 2])
                      - rot.apply([0.0, 0.0, self.rim_thickness / 2]))
            boxes.append(Box(f"rim{s}", tuple(centre), tuple(rot.as_euler("xyz")),
                             (length, width, self.rim_thickness), white))
        return boxes
