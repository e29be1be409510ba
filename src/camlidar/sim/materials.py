"""The street's materials: textures and LiDAR properties under names the builders refer to."""

from __future__ import annotations

import numpy as np

from camlidar.sim import textures as tx


class MaterialTable:
    """Materials in id order (the ids the mesh stores) and the id of each name."""

    def __init__(self) -> None:
        self.items: list[tx.Material] = []
        self.by_name: dict[str, int] = {}

    def add(self, m: tx.Material) -> int:
        self.by_name[m.name] = len(self.items)
        self.items.append(m)
        return len(self.items) - 1

    def __getitem__(self, name: str) -> int:
        return self.by_name[name]


def make_materials(rng: np.random.Generator) -> MaterialTable:
    """Every material a street uses; the textures (and so the table) are deterministic in ``rng``."""
    mt = MaterialTable()
    M = tx.Material  # noqa: N806
    mt.add(M("asphalt", tx.asphalt(rng), 2.5, reflectivity=0.12))
    mt.add(M("paint", tx.paint(rng), 2.0, reflectivity=0.7))
    mt.add(M("paving", tx.paving(rng), 2.5, reflectivity=0.25))
    mt.add(M("kerb", tx.concrete(rng), 2.0, reflectivity=0.3))
    mt.add(M("concrete", tx.concrete(rng), 4.0, reflectivity=0.3))
    mt.add(M("grass", tx.grass(rng), 3.0, reflectivity=0.4, lidar_roughness=0.02))
    mt.add(M("gravel", np.clip(tx.asphalt(rng) * np.array([2.2, 2.0, 1.7], np.float32), 0, 1), 3.0, reflectivity=0.3))
    mt.add(M("foliage", tx.foliage(rng), 1.5, reflectivity=0.45, lidar_roughness=0.06))
    mt.add(M("hedge", tx.foliage(rng), 1.2, reflectivity=0.45, lidar_roughness=0.04))
    mt.add(M("bark", tx.bark(rng), 1.0, reflectivity=0.3))
    mt.add(M("roof", tx.roof(rng), 4.0, reflectivity=0.1))
    mt.add(M("glass", tx.glass(rng), 2.0, reflectivity=0.05, dropout=0.6, glass=True))
    mt.add(M("metal", tx.metal(rng), 1.0, reflectivity=0.5))
    mt.add(M("darkmetal", tx.metal(rng, colour=(0.12, 0.13, 0.14)), 1.0, reflectivity=0.3))
    mt.add(M("rubber", tx.rubber(rng), 1.0, reflectivity=0.08, dropout=0.1))
    mt.add(M("carglass", tx.glass(rng) * 0.5, 1.0, reflectivity=0.05, dropout=0.5, glass=True))
    mt.add(M("frame_white", tx.metal(rng, colour=(0.85, 0.85, 0.82)), 1.0, reflectivity=0.6))
    mt.add(M("frame_dark", tx.metal(rng, colour=(0.15, 0.13, 0.12)), 1.0, reflectivity=0.2))
    mt.add(M("plastic_green", tx.metal(rng, colour=(0.1, 0.3, 0.15)), 1.0, reflectivity=0.3))
    mt.add(M("plastic_grey", tx.metal(rng, colour=(0.35, 0.36, 0.38)), 1.0, reflectivity=0.3))
    for i in range(4):
        mt.add(M(f"wood{i}", tx.planks(rng, vertical=bool(i % 2)), 2.0, reflectivity=0.35))
    for i in range(5):
        mt.add(M(f"brick{i}", tx.brick(rng), 1.6, reflectivity=0.3))
    for i in range(6):
        mt.add(M(f"plaster{i}", tx.plaster(rng), 3.0, reflectivity=0.45))
    for i in range(3):
        mt.add(M(f"stone{i}", tx.stone(rng), 3.0, reflectivity=0.4))
    colours = [(0.8, 0.8, 0.82), (0.05, 0.05, 0.06), (0.45, 0.46, 0.48), (0.55, 0.05, 0.05), (0.08, 0.15, 0.4),
               (0.25, 0.28, 0.25), (0.6, 0.55, 0.4), (0.7, 0.7, 0.72)]
    for i, c in enumerate(colours):
        mt.add(M(f"car{i}", tx.car_paint(rng, c), 1.0, reflectivity=0.15 + 0.5 * float(np.mean(c)),
                 dropout=0.25 if np.mean(c) < 0.1 else 0.0))
    for name in tx.POSTERS:
        mt.add(M(f"poster_{name}", tx.poster(name, rng), 1.0, reflectivity=0.5, decal=True))
    for k in range(3):
        mt.add(M(f"sign{k}", tx.sign_face(rng, k), 1.0, reflectivity=0.9, decal=True))
    return mt
