"""The registry of parameter blocks: every key of the estimator has a kind, its chart is gtsam's,
values copy through it, and a new kind is one entry."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from tagvio.errors import EstimatorError
from tagvio.estimator.keys import GRAVITY, TIME_OFFSET, B, E, K, T, V, X, elimination_ordering, is_state_key
from tagvio.estimator.landmarks import L
from tagvio.estimator.marginal import marginal_factor
from tagvio.estimator.params import PARAMS, ParamKind, ParamRegistry
from tagvio.estimator.window import subset
from tagvio.geometry.lie import se3_exp


def _values() -> gtsam.Values:
    v = gtsam.Values()
    v.insert(X(3), gtsam.Pose3(se3_exp(np.r_[0.1, -0.2, 0.3, 1.0, 2.0, 3.0])))
    v.insert(V(3), np.array([0.5, -0.1, 0.2]))
    v.insert(B(3), gtsam.imuBias.ConstantBias(np.array([0.1, 0.2, 0.3]), np.array([0.01, 0.02, 0.03])))
    v.insert(E(1), gtsam.Pose3(se3_exp(np.r_[0.0, 0.1, 0.0, 0.05, 0.0, 0.0])))
    v.insert(T(7), gtsam.Pose3(se3_exp(np.r_[3.0, 0.0, 0.1, 0.0, 1.0, 0.0])))
    v.insert(GRAVITY, gtsam.Unit3(np.array([0.1, -0.05, -1.0])))
    v.insert(TIME_OFFSET, np.array([0.004]))
    v.insert(L(11), np.array([1.0, 2.0, 5.0]))
    v.insert(K(0), np.array([458.0, 457.0, 367.0, 248.0, -0.28, 0.07, 2e-4, 1.8e-5]))
    return v


KINDS = {X(3): "pose", V(3): "velocity", B(3): "bias", E(1): "extrinsic", T(7): "tag_pose",
         GRAVITY: "gravity", TIME_OFFSET: "time_offset", L(11): "map_point", K(0): "intrinsics"}


def test_every_key_of_the_estimator_has_its_kind_and_role() -> None:
    for key, name in KINDS.items():
        assert PARAMS.of(key).name == name
    assert {k for k in KINDS if PARAMS.role(k) == "state"} == {X(3), V(3), B(3)}
    assert [PARAMS.role(k) for k in (L(11), E(1), T(7), GRAVITY, TIME_OFFSET, K(0))] == [
        "landmark", "static", "static", "static", "static", "static"]
    assert is_state_key(B(3)) and not is_state_key(K(0)) and not is_state_key(L(11))


def test_chart_is_gtsams_local_coordinates_and_retract_inverts_it() -> None:
    v = _values()
    rng = np.random.default_rng(0)
    for key in KINDS:
        dim, local, _ = PARAMS.chart(key, v)
        kind = PARAMS.of(key)
        x0 = kind.read(v, key)
        assert dim == {"gravity": 2, "time_offset": 1, "velocity": 3, "map_point": 3, "intrinsics": 8}.get(
            kind.name, 6)
        d = rng.normal(0, 1e-2, dim)
        moved = gtsam.Values()
        moved.insert(key, kind.retract(x0, d))
        np.testing.assert_allclose(local(moved), d, atol=1e-10)
        if not kind.euclidean:  # the chart is gtsam's own
            np.testing.assert_allclose(kind.local(x0, kind.retract(x0, d)), np.asarray(x0.localCoordinates(
                x0.retract(d))), atol=1e-12)


def test_subset_copies_every_kind_and_keys_of_no_kind() -> None:
    v = _values()
    other = int(gtsam.symbol("q", 2))  # no registered kind: copied by gtsam's generic insert
    v.insert(other, gtsam.Rot3.Rx(0.3))
    keys = [*KINDS, other]
    out = subset(v, keys)
    assert sorted(int(k) for k in out.keys()) == sorted(keys)
    for key in KINDS:
        kind = PARAMS.of(key)
        np.testing.assert_array_equal(kind.read_array(out, key), kind.read_array(v, key))
    assert out.atRot3(other).equals(gtsam.Rot3.Rx(0.3), 1e-15)


def test_elimination_order_landmarks_then_states_newest_first_then_statics() -> None:
    keys = [E(0), X(1), L(4), V(2), GRAVITY, X(2), B(1), K(0), L(1), T(3)]
    order = elimination_ordering(keys)
    assert order[:2] == [L(4), L(1)]
    assert set(order[2:6]) == {X(2), V(2), X(1), B(1)}
    assert all(PARAMS.of(k).role == "static" for k in order[6:])
    idx = [k & ((1 << 56) - 1) for k in order[2:6]]
    assert idx == sorted(idx, reverse=True)


def test_unknown_letter_is_a_clear_error() -> None:
    with pytest.raises(EstimatorError, match=r"variable q2: no parameter kind has the key letter 'q'"):
        PARAMS.of(int(gtsam.symbol("q", 2)))


def test_a_new_static_kind_is_one_entry() -> None:
    # IMU accelerometer scale factors as a Vector3 block: the registry then copies, charts and
    # marginalizes it with no other change
    scale = ParamKind("accel_scale", "s", np.ndarray, "atVector", 3, "static", "accel_scale",
                      "PriorFactorVector", lambda x: np.asarray(x, dtype=np.float64).reshape(-1),
                      euclidean=True)
    reg = PARAMS.with_kind(scale)
    key = scale.key(0)
    v = gtsam.Values()
    v.insert(key, np.array([1.0, 1.01, 0.99]))
    assert reg.of(key) is scale and PARAMS.get(key) is None
    dim, local, _ = reg.chart(key, v)
    assert dim == 3 and np.allclose(local(v), 0.0)
    np.testing.assert_array_equal(reg.subset(v, [key]).atVector(key), [1.0, 1.01, 0.99])
    prior = scale.prior(key, np.ones(3), gtsam.noiseModel.Isotropic.Sigma(3, 0.1))
    assert prior.error(v) == pytest.approx(0.5 * (0.01**2 + 0.01**2) / 0.01)
    with pytest.raises(ValueError, match="letter or name already taken"):
        reg.with_kind(scale)
    with pytest.raises(ValueError, match="letter or name already taken"):
        ParamRegistry([*PARAMS, ParamKind("other", "x", gtsam.Pose3, "atPose3", 6, "state", "o",
                                          "PriorFactorPose3", lambda x: x)])


def test_marginal_on_intrinsics_and_gravity_goes_through_the_registry_charts() -> None:
    v = _values()
    keys = [K(0), GRAVITY]
    rng = np.random.default_rng(1)
    A = rng.normal(size=(10, 10))
    b = rng.normal(size=10)
    lin = gtsam.JacobianFactor(K(0), A[:, :8], GRAVITY, A[:, 8:], b, gtsam.noiseModel.Unit.Create(10))
    f = marginal_factor(lin, subset(v, keys))
    assert not isinstance(f, gtsam.LinearContainerFactor)  # gravity: the basis-aware marginal
    # at the linearization point its error is that of the linear factor at zero step
    assert f.error(v) == pytest.approx(0.5 * float(b @ b), rel=1e-9)
    only_k = gtsam.JacobianFactor(K(0), A[:, :8], b, gtsam.noiseModel.Unit.Create(10))
    assert isinstance(marginal_factor(only_k, subset(v, [K(0)])), gtsam.LinearContainerFactor)


def test_no_key_letter_dispatch_outside_the_registry() -> None:
    """Variables are told apart by the registry alone: no module reads a key's character or makes
    a Symbol key by letter outside ``params.py``."""
    import re
    from pathlib import Path

    root = Path(__file__).parents[2] / "src" / "tagvio"
    pattern = re.compile(r"Symbol\(|\.chr\(\)|>> *56|gtsam\.symbol\(|symbolChr|symbol_shorthand")
    found = [f"{p.relative_to(root)}:{n}: {line.strip()}"
             for p in sorted(root.rglob("*.py")) if p.name != "params.py"
             for n, line in enumerate(p.read_text().splitlines(), 1) if pattern.search(line)]
    assert found == []


@pytest.mark.parametrize("extra", [0, 400], ids=["copy-and-erase", "insert"])
def test_subset_of_few_or_many_values_is_the_same_and_names_a_missing_key(extra: int) -> None:
    """subset() copies and erases the other keys of small values and inserts the wanted ones
    from large values: the same result either way, a missing key named."""
    v = _values()
    for i in range(extra):
        v.insert(X(100 + i), gtsam.Pose3(gtsam.Rot3.Rz(0.001 * i), np.array([i, 0.0, 0.0])))
    keys = [X(3), GRAVITY, V(3), K(0)]
    out = subset(v, keys)
    assert sorted(int(k) for k in out.keys()) == sorted(keys)
    for key in keys:
        kind = PARAMS.of(key)
        np.testing.assert_array_equal(kind.read_array(out, key), kind.read_array(v, key))
    with pytest.raises(EstimatorError, match=r"variable x77: not in the values"):
        subset(v, [X(3), X(77)])
