"""Bad input to marker detection and the marker via-point mapper."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import torchpwlfd as tp

from .battery import bad, bad_input_test, F64, mutation, mutation_test, VE, VT


# --- perception and simulation -----------------------------------------------------------------
_K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
bad("markers-float-image", VT, "image", lambda c: tp.perception.detect_markers(np.zeros((48, 64), np.float64) + 0.5, _K, None, 0.05))
bad("markers-image-shape", VE, "image", lambda c: tp.perception.detect_markers(np.zeros((4, 4, 2), np.uint8), _K, None, 0.05))
bad("markers-camera-matrix", VE, "camera_matrix", lambda c: tp.perception.detect_markers(np.zeros((48, 64), np.uint8), _K[:2], None, 0.05))
bad("markers-length-negative", VE, "marker_length", lambda c: tp.perception.detect_markers(np.zeros((48, 64), np.uint8), _K, None, -0.05))
bad("markers-dictionary", VE, "dictionary", lambda c: tp.perception.detect_markers(np.zeros((48, 64), np.uint8), _K, None, 0.05, "DICT_NOPE"))
bad("mapper-negative-id", VE, "marker_ids must be non-negative",
    lambda c: tp.perception.MarkerViaPointMapper([-1], [0.5], (torch.zeros(3), torch.tensor([0.0, 0, 0, 1]))))
bad("mapper-t-length", VE, "t has 2 via times but marker_ids has 1",
    lambda c: tp.perception.MarkerViaPointMapper([1], [0.5, 0.7], (torch.zeros(3), torch.tensor([0.0, 0, 0, 1]))))
bad("mapper-camera-pose-nonrigid", VE, "camera_pose", lambda c: tp.perception.MarkerViaPointMapper([1], [0.5], torch.ones(4, 4)))

@mutation("perception")
def _(c, x):
    pytest.importorskip("cv2")
    from torchpwlfd.perception.synthetic import camera_matrix_from_fov, render_markers

    k = camera_matrix_from_fov((320, 240), math.radians(60))
    pose = (torch.tensor([[0.0, 0.0, 0.5]], dtype=F64), torch.tensor([[1.0, 0.0, 0.0, 0.0]], dtype=F64))
    image = render_markers(pose, k, (320, 240), 0.08, [3])
    image = torch.as_tensor(np.ascontiguousarray(image))
    observations = tp.perception.detect_markers(x(image), x(k), None, 0.08)
    assert [o.id for o in observations] == [3]
    mapper = tp.perception.MarkerViaPointMapper([3], x(torch.tensor([0.5], dtype=F64)),
                                               (x(torch.zeros(3, dtype=F64)), x(torch.tensor([0.0, 0, 0, 1], dtype=F64))))
    mapper([(3, x(observations[0].position.clone()), x(observations[0].quaternion.clone()))])


test_bad_input = bad_input_test(__name__)
test_caller_tensors_are_never_mutated = mutation_test(__name__)
