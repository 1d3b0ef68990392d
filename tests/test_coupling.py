"""Mutual coupling of close tags (`antspin.coupling`) and `fused`'s second pass with it."""

from __future__ import annotations

import numpy as np
import pytest

from antspin.coupling import LOSS_AT_2CM_DB, MAX_LOSS_DB, grid_pitch_m, loss_at_db, rssi_loss_db
from antspin.methods import get_method
from antspin.sim import load_scene, simulate
from app.bench import SCENES


def test_a_neighbour_at_2cm_takes_the_measured_loss_both_ways_and_a_lone_tag_none():
    pair = np.array([[0.0, 0.75, 0.5], [0.02, 0.75, 0.5]])
    assert np.allclose(rssi_loss_db(pair, pair), 2 * LOSS_AT_2CM_DB, atol=0.02)
    far = np.array([[0.0, 0.75, 0.5], [0.30, 0.75, 0.5]])
    assert np.all(rssi_loss_db(far, far) < 0.01)


def test_a_tag_inside_a_dense_grid_loses_more_than_one_at_its_corner():
    grid = np.array([[x, 0.75, z] for x in np.arange(5) * 0.06 for z in np.arange(5) * 0.06])
    lost = rssi_loss_db(grid, grid).reshape(5, 5)
    assert lost[2, 2] > lost[0, 0] + 3.0


def test_the_pitch_of_a_grid_from_its_spread():
    u, v = np.meshgrid(np.arange(8) * 0.06, np.arange(5) * 0.06)
    assert abs(grid_pitch_m(u.ravel(), v.ravel()) - 0.06) < 0.01
    u, v = np.meshgrid(np.arange(5) * 0.15, np.arange(4) * 0.15)
    assert abs(grid_pitch_m(u.ravel(), v.ravel()) - 0.15) < 0.03


def test_fused_no_longer_puts_a_dense_shelf_low():
    """On the 6 cm-pitch shelf a tag inside the grid reads weaker than the references at its
    corners, and without the coupling term it is put below where it is (path loss takes the
    loss for distance). The second pass removes most of that bias."""
    scene, params = load_scene(SCENES / "dense-shelf.json")
    capture = simulate(scene, params, seed=0)
    truth = {t.epc: t.position_m for t in capture.scene.targets}

    def z_bias(**options):
        est = get_method("fused", **options).locate(capture)
        return float(np.mean([t.position_m[2] - truth[t.epc][2] for t in est.tags if t.located]))

    without, with_coupling = z_bias(coupling=False), z_bias()
    assert without < -0.10
    assert abs(with_coupling) < 0.5 * abs(without)


def test_the_loss_at_a_candidate_position_and_its_slope():
    """`loss_at_db` is `rssi_loss_db` of one position against fixed neighbours, its gradient
    that of finite differences, and zero (with the loss at its cap) deep inside a crowd."""
    rng = np.random.default_rng(3)
    neighbours = rng.normal(0.0, 0.1, (25, 3))
    for p in rng.normal(0.0, 0.08, (5, 3)):
        loss, grad = loss_at_db(p, neighbours)
        assert loss == pytest.approx(float(rssi_loss_db(p[None], neighbours)[0]), rel=1e-12)
        if loss < 2 * MAX_LOSS_DB:
            h = 1e-6
            numeric = [(loss_at_db(p + h * e, neighbours)[0] - loss_at_db(p - h * e, neighbours)[0]) / (2 * h)
                       for e in np.eye(3)]
            assert np.allclose(grad, numeric, rtol=1e-5, atol=1e-6)
    crowd = rng.normal(0.0, 0.005, (40, 3))
    capped, flat = loss_at_db(np.zeros(3), crowd)
    assert capped == 2 * MAX_LOSS_DB and not flat.any()
    assert loss_at_db(np.zeros(3), np.empty((0, 3)))[0] == 0.0


def test_a_tag_the_first_pass_put_below_the_grid_is_solved_back_towards_it():
    """The second pass takes a target's loss to its neighbours at every position it tries: a
    tag the first pass put below the 6 cm grid, where no neighbour takes anything, is no
    longer held there by the small loss it had at that place (seed 0: 54 cm off when the
    loss was held at the first pass's value; 35 cm now)."""
    scene, params = load_scene(SCENES / "dense-shelf.json")
    capture = simulate(scene, params, seed=0)
    truth = {t.epc: t.position_m for t in capture.scene.targets}
    est = get_method("fused").locate(capture)
    worst = max(float(np.linalg.norm(t.position_m - truth[t.epc])) for t in est.tags if t.located)
    assert worst < 0.4
