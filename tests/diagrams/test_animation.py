"""The arm animation: the arm's own DH kinematics, frame sampling and the GIF itself."""

import math

import numpy as np
import pytest
from PIL import Image

from limb_mpc.diagrams import animation
from limb_mpc.diagrams.run_folder import animations_folder
from limb_mpc.systems.body import dynamics
from limb_mpc.systems.body.arm_parameters import ArmParameters
from tests.synthetic_runs import make_run_folder

SPATIAL = ArmParameters.spatial_arm_7dof()


def planar_arm(lengths) -> ArmParameters:
    """A planar chain (alpha = d = 0) of the given link lengths (m)."""
    n = len(lengths)
    return ArmParameters(
        a=np.array(lengths, float), d=np.zeros(n), alpha=np.zeros(n), theta_offset=np.zeros(n),
        mass=np.ones(n), com=np.zeros((n, 3)), inertia=np.tile(np.eye(3), (n, 1, 1)),
        q_lower=np.full(n, -4.0), q_upper=np.full(n, 4.0), tau_lower=np.full(n, -1.0),
        tau_upper=np.full(n, 1.0))


def test_joint_positions_of_a_right_angle_posture():
    # Up one link, then a right turn: shoulder (0, 0), elbow (0, 1), wrist (1, 1), tip (3, 1).
    joints = animation.joint_positions(planar_arm([1.0, 1.0, 2.0]), [math.pi / 2, -math.pi / 2, 0])
    np.testing.assert_allclose(joints, [[0, 0, 0], [0, 1, 0], [1, 1, 0], [3, 1, 0]], atol=1e-12)


def test_joint_positions_of_many_postures_at_once():
    q = np.array([[0.0, 0.0], [math.pi, 0.0]])
    joints = animation.joint_positions(planar_arm([1.0, 0.5]), q)
    assert joints.shape == (2, 3, 3)
    np.testing.assert_allclose(joints[1, -1], [-1.5, 0.0, 0.0], atol=1e-12)


def test_joint_positions_of_the_spatial_arm_are_its_frame_origins():
    q = np.random.default_rng(2).uniform(SPATIAL.q_lower, SPATIAL.q_upper)
    joints = animation.joint_positions(SPATIAL, q)
    np.testing.assert_array_equal(joints[0], np.zeros(3))
    np.testing.assert_allclose(joints[1:], dynamics.link_poses(SPATIAL, q)[:, :3, 3], atol=0)
    np.testing.assert_allclose(joints[-1], dynamics.end_effector_position(SPATIAL, q), atol=0)
    # The humerus (d_3) and forearm (d_5): the elbow and wrist sit their lengths apart.
    assert np.linalg.norm(joints[3] - joints[2]) == pytest.approx(0.29827, abs=1e-12)
    assert np.linalg.norm(joints[5] - joints[4]) == pytest.approx(0.247374, abs=1e-12)
    assert not animation.is_planar(joints)


def test_disturbance_point_lies_on_its_link_at_its_point():
    arm = planar_arm([1.0, 1.0, 2.0])
    q = [math.pi / 2, -math.pi / 2, 0.0]
    local = [dynamics.point_at_distance(arm, link, s)
             for link, s in ((1, 1.0), (2, 0.25), (3, 0.5))]
    points = animation.disturbance_points(arm, q, links=[1, 2, 3], points=local)
    np.testing.assert_allclose(points, [[0, 1, 0], [0.25, 1, 0], [1.5, 1, 0]], atol=1e-12)


def test_disturbance_point_on_the_spatial_forearm_is_where_the_plant_applies_it():
    q = np.random.default_rng(4).uniform(SPATIAL.q_lower, SPATIAL.q_upper)
    point = [0.01, -0.12, 0.02]
    (world,) = animation.disturbance_points(SPATIAL, q, [5], [point])
    np.testing.assert_allclose(world, dynamics.point_position(SPATIAL, q, 5, point), atol=1e-15)
    # Mid-forearm: between the elbow and the wrist.
    joints = animation.joint_positions(SPATIAL, q)
    middle = animation.disturbance_points(SPATIAL, q, [5], [[0.0, -0.247374 / 2, 0.0]])[0]
    np.testing.assert_allclose(middle, 0.5 * (joints[4] + joints[5]), atol=1e-12)


def test_frames_are_sampled_at_fps_of_simulated_time():
    t = np.round(np.arange(0.0, 2.0 + 1e-9, 0.01), 10)
    indices = animation.frame_indices(t, fps=10)
    assert indices.size == 21
    np.testing.assert_allclose(t[indices], np.arange(21) / 10)
    with pytest.raises(ValueError, match="fps"):
        animation.frame_indices(t, fps=0)


@pytest.mark.slow
def test_gif_has_one_frame_per_step_of_the_frame_rate(tmp_path):
    run_dir = make_run_folder(tmp_path / "run", duration=1.0)
    gif = animation.animate_run(run_dir, variant="known", fps=10)
    # Beside the run folder, not in it: a rerun replaces the folder whole.
    assert gif == tmp_path / "run.animations" / "known.gif"
    assert gif == animations_folder(run_dir) / "known.gif"
    with Image.open(gif) as image:
        assert image.format == "GIF"
        assert image.n_frames == 11  # 0.0, 0.1, ..., 1.0 s
        assert image.info["duration"] == 100  # ms per frame: played in real time
        assert image.size[0] == image.size[1]  # the planar limb: one view, square


@pytest.mark.slow
def test_gif_of_the_spatial_arm_shows_two_projections_side_by_side(tmp_path):
    run_dir = make_run_folder(tmp_path / "run", ("unknown",), arm=SPATIAL, duration=0.6,
                              window=(0.2, 0.5))
    gif = animation.animate_run(run_dir, fps=10)
    with Image.open(gif) as image:
        assert image.n_frames == 7
        width, height = image.size
        assert width == pytest.approx(2 * height, rel=0.02)  # front and top views


def test_gif_defaults_to_the_first_variant_and_rejects_an_unknown_one(tmp_path):
    run_dir = make_run_folder(tmp_path / "run", duration=0.2)
    out = animation.animate_run(run_dir, out=tmp_path / "arm.gif", fps=10)
    assert out == tmp_path / "arm.gif" and out.exists()
    with pytest.raises(ValueError, match="variant"):
        animation.animate_run(run_dir, variant="nonexistent")


def test_gif_needs_the_resolved_scenario_for_the_arm(tmp_path):
    run_dir = make_run_folder(tmp_path / "run", duration=0.2)
    (run_dir / "scenario.yaml").unlink()
    with pytest.raises(FileNotFoundError, match="scenario.yaml"):
        animation.animate_run(run_dir, fps=10)
