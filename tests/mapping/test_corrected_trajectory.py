"""`corrected_trajectory` in blocks (issue 16: no transient growing with the run) equals the
correction applied to the whole trajectory at once."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from toolkit.geometry.trajectory import Trajectory
from toolkit.mapping import pipeline
from toolkit.mapping.pipeline import MappingResult, corrected_trajectory, node_corrections


def _poses(rng: np.random.Generator, n: int, scale: float) -> np.ndarray:
    out = np.tile(np.eye(4), (n, 1, 1))
    out[:, :3, :3] = Rotation.from_rotvec(rng.normal(scale=scale, size=(n, 3))).as_matrix()
    out[:, :3, 3] = rng.normal(scale=10 * scale, size=(n, 3))
    return out


def test_blocks_equal_the_whole_trajectory_at_once(monkeypatch):
    rng = np.random.default_rng(4)
    t = np.sort(rng.uniform(0.0, 10.0, 1003))
    traj = Trajectory(t, _poses(rng, len(t), 0.5))
    node_t = np.linspace(-0.5, 10.5, 12)  # knots beyond both ends: clamped like the whole
    initial = _poses(rng, len(node_t), 0.3)
    result = MappingResult(node_t, initial, initial @ _poses(rng, len(node_t), 0.02), [], None, {})
    whole = np.einsum("nij,njk->nik", node_corrections(result).interpolate(t), traj.poses)
    monkeypatch.setattr(pipeline, "CORRECTION_BLOCK", 97)  # blocks that do not divide the length
    got = corrected_trajectory(traj, result)
    np.testing.assert_array_equal(got.t, t)
    np.testing.assert_allclose(got.poses, whole, rtol=0, atol=1e-12)
