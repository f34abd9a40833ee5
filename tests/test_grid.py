"""Properties of the view grid's moves and shortest paths."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st
import numpy as np
import pytest

from bilinear_aod.scenes.grid import DIRECTIONS, GRID, N_VIEWS

views = st.integers(0, N_VIEWS - 1)
steps = st.integers(1, 6)


@given(views, steps)
def test_left_and_right_undo_each_other(v, k):
    assert GRID.move(GRID.move(v, 'left', k), 'right', k) == v


@given(views)
def test_azimuth_wraps_after_a_full_turn(v):
    assert GRID.move(v, 'right', GRID.n_cols) == v


@given(views, st.sampled_from(DIRECTIONS), steps)
def test_a_long_move_is_repeated_single_moves(v, d, k):
    w = v
    for _ in range(k):
        w = GRID.move(w, d)
    assert GRID.move(v, d, k) == w


@given(views, steps)
def test_up_and_down_stop_at_the_edges(v, k):
    row, col = GRID.cell(v)
    assert GRID.cell(GRID.move(v, 'up', k)) == (min(row + k, GRID.n_rows - 1), col)
    assert GRID.cell(GRID.move(v, 'down', k)) == (max(row - k, 0), col)
    top = GRID.index(GRID.n_rows - 1, col)
    assert GRID.move(top, 'up') == top


@given(views, st.sampled_from(DIRECTIONS))
def test_moves_stay_on_the_grid(v, d):
    assert 0 <= GRID.move(v, d) < N_VIEWS


@given(st.lists(views, min_size=1, max_size=5), st.integers(1, 4))
def test_distances_obey_the_triangle_inequality(goals, max_step):
    dist = GRID.distances(goals, max_step)
    assert (dist[goals] == 0).all()
    assert (dist >= 0).all()
    for v in range(0, N_VIEWS, 7):
        for d, s in GRID.actions(max_step):
            assert dist[v] <= dist[GRID.move(v, d, s)] + 1


def test_distance_examples():
    goal = GRID.index(3, 0)
    assert GRID.distances([goal])[GRID.index(3, 9)] == 9
    assert GRID.distances([goal], max_step=4)[GRID.index(3, 9)] == 3
    assert GRID.distances([goal])[GRID.index(0, 17)] == 4


def test_bad_moves():
    with pytest.raises(ValueError, match='unknown direction'):
        GRID.move(0, 'north')
    with pytest.raises(ValueError, match='at least 1'):
        GRID.move(0, 'left', 0)
    with pytest.raises(IndexError, match='outside 0..125'):
        GRID.move(126, 'left')
    assert np.array_equal(GRID.distances(np.zeros(N_VIEWS, bool)), np.full(N_VIEWS, -1))
