"""Table chain kinematics against finite differences of scipy rotations."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from analysis.kinematics import AxisChain, axis_vector, lever_arm_acceleration

CHAINS = [
    ("zyx", ["+z", "+y", "+x"]),
    ("x-z", ["+x", "-z"]),
    ("zxz", ["+z", "+x", "+z"]),
    ("y", ["-y"]),
]


def chain_of(axes):
    return AxisChain(tuple(f"a{i}" for i in range(len(axes))), np.array([axis_vector(a) for a in axes]))


def rotation_at(chain, angles):
    r = Rotation.identity()
    for axis, angle in zip(chain.axes, angles):
        r = r * Rotation.from_rotvec(axis * angle)
    return r


@pytest.mark.parametrize("name, axes", CHAINS)
def test_platform_rotation_matches_composed_rotations(name, axes):
    chain = chain_of(axes)
    rng = np.random.default_rng(1)
    angles = rng.uniform(-4, 4, (5, chain.n))
    got = chain.platform_to_base(angles)
    for k in range(5):
        want = rotation_at(chain, angles[k])
        assert (want.inv() * got[k]).magnitude() < 1e-12


@pytest.mark.parametrize("name, axes", CHAINS)
def test_angular_velocity_and_acceleration_match_finite_differences(name, axes):
    chain = chain_of(axes)
    rng = np.random.default_rng(2)
    th0, w0, a0 = rng.uniform(-3, 3, chain.n), rng.uniform(-2, 2, chain.n), rng.uniform(-5, 5, chain.n)

    def state(t):
        return th0 + w0 * t + 0.5 * a0 * t * t, w0 + a0 * t

    t, h = 0.3, 1e-5
    th, w = state(t)
    omega, alpha = chain.motion(th[None], w[None], a0[None])
    # omega: R^T dR/dt = [omega x]
    r0, rp, rm = (rotation_at(chain, state(x)[0]) for x in (t, t + h, t - h))
    delta = (r0.inv() * rp).as_rotvec() - (r0.inv() * rm).as_rotvec()
    assert np.allclose(omega[0], delta / (2 * h), atol=1e-8)
    om_p = chain.motion(state(t + h)[0][None], state(t + h)[1][None])[0][0]
    om_m = chain.motion(state(t - h)[0][None], state(t - h)[1][None])[0][0]
    assert np.allclose(alpha[0], (om_p - om_m) / (2 * h), atol=1e-6)


def test_lever_arm_acceleration_is_the_second_derivative_of_position():
    chain = chain_of(["+z", "+y", "+x"])
    th0, w0, a0 = np.array([0.1, -0.4, 1.0]), np.array([2.0, -1.0, 0.5]), np.array([3.0, 1.0, -2.0])
    r = np.array([0.1, -0.05, 0.2])

    def pos(t):
        return rotation_at(chain, th0 + w0 * t + 0.5 * a0 * t * t).apply(r)

    t, h = 0.2, 1e-4
    acc_base = (pos(t + h) - 2 * pos(t) + pos(t - h)) / h**2
    th, w = th0 + w0 * t + 0.5 * a0 * t * t, w0 + a0 * t
    omega, alpha = chain.motion(th[None], w[None], a0[None])
    got = lever_arm_acceleration(omega, alpha, r)[0]
    assert np.allclose(rotation_at(chain, th).apply(got), acc_base, atol=1e-5)


def test_heading_turns_the_base_clockwise_from_north():
    chain = AxisChain(("a",), np.array([[0.0, 0.0, 1.0]]), heading=np.radians(90))
    # base y points along the heading (East at 90 deg)
    assert np.allclose(chain.platform_to_enu_matrix(np.zeros((1, 1)))[0] @ [0, 1, 0], [1, 0, 0], atol=1e-15)


@pytest.mark.parametrize("name, axes", CHAINS)
def test_vectors_turned_axis_by_axis_equal_the_composed_matrices(name, axes):
    """in_platform (Rodrigues per axis, one matrix where an angle holds over the
    block) against the composed rotation matrices, on blocks where every axis
    turns and where only one does."""
    chain = chain_of(axes)
    rng = np.random.default_rng(3)
    vectors = rng.normal(size=(2, 3))
    for turning in (range(chain.n), [chain.n - 1], [0]):
        angles = np.tile(rng.uniform(-4, 4, chain.n), (50, 1))
        for i in turning:
            angles[:, i] += np.linspace(0.0, 3.0, 50)
        got, axes_p = (x.transpose(2, 0, 1) for x in chain.in_platform(angles, vectors))  # (N, k, 3)
        to_base = chain.platform_to_base_matrix(angles)
        want = np.einsum("nji,kj->nki", to_base, vectors)
        assert np.allclose(got, want, rtol=0, atol=1e-14)
        # each axis in platform coordinates: the base vector a_i turned by axes i+1..n only
        for i in range(chain.n):
            partial = AxisChain(chain.names[i + 1:], chain.axes[i + 1:]) if i + 1 < chain.n else None
            want_axis = (np.broadcast_to(chain.axes[i], (50, 3)) if partial is None
                         else np.einsum("nji,j->ni", partial.platform_to_base_matrix(angles[:, i + 1:]), chain.axes[i]))
            assert np.allclose(axes_p[:, i], want_axis, rtol=0, atol=1e-14)
