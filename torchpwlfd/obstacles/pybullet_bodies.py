"""The obstacles as PyBullet bodies: moved to :mod:`torchpwlfd.sim.obstacle_bodies` (PyBullet is the
simulator's layer); this path stays for the code that imports it from here."""

from torchpwlfd.sim.obstacle_bodies import create_body, load_into_pybullet, pybullet_geometry, write_urdf

__all__ = ["create_body", "load_into_pybullet", "write_urdf", "pybullet_geometry"]
