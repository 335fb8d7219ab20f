"""References of the experiment's error budget: what no method can beat on a test sequence."""

from __future__ import annotations

import numpy as np
from scipy.spatial.distance import cdist

from hulltrack.motion.skeleton import N_JOINTS, Motion, forward_kinematics, remove_heading

__all__ = ["nearest_pose_mm"]


def nearest_pose_mm(train_poses: np.ndarray, test: Motion) -> np.ndarray:
    """(T,) per-frame RMS joint error (mm) of the training pose nearest to each test frame.

    A reference, not a method: the error left if the tracker picked, at every frame, the best
    of the set's training poses (any action), on the test subject's skeleton, root-relative and
    heading-free like ``tracker.metrics.pose_error``. The GPDM's mean poses can interpolate
    between training poses, but far from this the appearance is what misleads the tracker.
    """
    pt = forward_kinematics(test.skeleton, remove_heading(test.poses)).reshape(len(test), -1)
    pr = forward_kinematics(test.skeleton, remove_heading(np.asarray(train_poses)))
    d2 = cdist(pt, pr.reshape(len(pr), -1), "sqeuclidean").min(axis=1) / N_JOINTS
    return 1000.0 * np.sqrt(d2)
