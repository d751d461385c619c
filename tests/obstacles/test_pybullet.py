"""Obstacles loaded into PyBullet have the geometry of their signed distances (PyBullet's closest points as oracle)."""

from __future__ import annotations

import pytest
import torch

from torchpwlfd.obstacles import Box, Capsule, Sphere, create_body, write_urdf
from torchpwlfd.obstacles.pybullet_bodies import pybullet_geometry

PROBE = 0.005  # m, radius of the probe sphere


def _shapes():
    q = torch.tensor([0.2, -0.3, 0.4, 0.8], dtype=torch.float64)
    return [Sphere([0.3, -0.2, 0.5], 0.1), Box([0.05, 0.1, 0.15], [0.5, 0.1, 0.3], q / q.norm()),
            Capsule([0.1, 0.2, 0.3], [0.3, 0.1, 0.5], 0.06)]


def _probe_distances(p, client, body, points):
    probe_shape = p.createCollisionShape(p.GEOM_SPHERE, radius=PROBE, physicsClientId=client)
    probe = p.createMultiBody(baseMass=0, baseCollisionShapeIndex=probe_shape, physicsClientId=client)
    out = []
    for x in points.tolist():
        p.resetBasePositionAndOrientation(probe, x, [0, 0, 0, 1], physicsClientId=client)
        closest = p.getClosestPoints(body, probe, 10.0, physicsClientId=client)
        out.append(min(c[8] for c in closest) + PROBE)
    return torch.tensor(out, dtype=torch.float64)


@pytest.mark.parametrize("index", [0, 1, 2], ids=["sphere", "box", "capsule"])
@pytest.mark.parametrize("from_urdf", [False, True], ids=["body", "urdf"])
def test_pybullet_distances_match_the_signed_distance(index, from_urdf, tmp_path):
    p = pytest.importorskip("pybullet")
    obstacle = _shapes()[index]
    client = p.connect(p.DIRECT)
    try:
        if from_urdf:
            body = p.loadURDF(write_urdf(obstacle, tmp_path / "obstacle.urdf"), useFixedBase=True, physicsClientId=client)
        else:
            body = create_body(obstacle, client)
        g = torch.Generator().manual_seed(index)
        centre = torch.tensor(pybullet_geometry(obstacle)["position"], dtype=torch.float64)
        points = centre + (torch.rand((40, 3), generator=g, dtype=torch.float64) * 2 - 1) * 0.4
        phi, _ = obstacle.signed_distance(points)
        outside = phi > 2 * PROBE
        measured = _probe_distances(p, client, body, points[outside])
        # Bullet's convex distance (GJK/EPA) is accurate to about 1e-4 m at these sizes
        assert torch.allclose(measured, phi[outside], atol=1e-3)
    finally:
        p.disconnect(client)


def test_batched_or_2d_obstacles_are_refused():
    with pytest.raises(ValueError, match="one 3-D obstacle"):
        pybullet_geometry(Sphere(torch.zeros(2, 3), torch.ones(2)))
    with pytest.raises(ValueError, match="one 3-D obstacle"):
        pybullet_geometry(Sphere([0.0, 0.0], 1.0))
    assert pybullet_geometry(Sphere(torch.zeros(2, 3), torch.ones(2)).select(1))["radius"] == 1.0  # passed through: no arithmetic
