"""Another program of the same CFs (cf_sim_bridge.programs): a draw is deterministic per seed,
stays in its ranges, holds every CF at its nominal poses, and bad requests are clear errors."""
from __future__ import annotations

import argparse
import dataclasses
import math

import numpy as np
import pytest

from cf_sim_bridge.programs import (
    allowed_axes,
    contact_check,
    draw_program,
    euler_from_matrix,
    labelled_sequence,
    resolved_states,
    sequence_problem,
    visits,
)
from cf_sim_bridge.record import add_arguments, program_overrides
from cf_sim_bridge.scene import SceneConfig
from cf_sim_bridge.tasks import TaskError, load_task, parse_task, realise_task, tilt_matrix

HALF = 0.5 * SceneConfig().cube_side_m
SEEDS = (1, 2, 3, 17, 123)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(a.T @ b) - 1.0) / 2.0))))


@pytest.mark.parametrize('task', ['A', 'B'])
def test_a_draw_is_deterministic_per_seed_and_differs_between_seeds(task):
    a, da = draw_program(load_task(task), 7, {'shuffle': True})
    b, db = draw_program(load_task(task), 7, {'shuffle': True})
    c, _ = draw_program(load_task(task), 8, {'shuffle': True})
    assert a.waypoints == b.waypoints and da == db
    assert a.waypoints != c.waypoints


@pytest.mark.parametrize('seed', SEEDS)
def test_a_draw_stays_in_its_ranges_and_holds_every_cf(seed):
    task = load_task('A')
    settings = {'force_scale': [0.7, 1.3], 'gap_scale': [0.8, 1.25], 'tilt_deg': 5.0}
    program, draw = draw_program(task, seed, settings)
    assert program.sequence == task.sequence
    assert draw.order == tuple(range(len(task.waypoints)))
    for old, new in zip(task.waypoints, program.waypoints):
        assert set(old.press_n) == set(new.press_n) and set(old.gap_m) == set(new.gap_m)
        for plane, force in old.press_n.items():
            assert 0.7 * force <= new.press_n[plane] <= 1.3 * force
        for plane, gap in old.gap_m.items():
            assert 0.8 * gap <= new.gap_m[plane] <= 1.25 * gap
        assert (old.tilt_deg is None) == (new.tilt_deg is None)
        if old.tilt_deg is not None:
            # at most 5 deg about each of at most 3 axes
            turn = _angle_deg(tilt_matrix(old.tilt_deg), tilt_matrix(new.tilt_deg))
            assert turn <= 5.0 * math.sqrt(3.0) + 1e-9
    for w, (state, tilt, _) in zip(program.waypoints, resolved_states(program.waypoints)):
        pressed = [k for k, p in enumerate(('floor', 'wall_x', 'wall_y')) if state[p][0] == 'press']
        if w.cf and w.hold_s > 0 and pressed:
            label, margin = contact_check(tilt_matrix(tilt), pressed, HALF)
            assert label == w.cf and margin >= 0.003
    # it realises as any task does
    plan = realise_task(program, np.random.default_rng(0), SceneConfig().corner_m,
                        2 * HALF, 2000.0)
    assert [s.cf for s in plan.segments if s.cf] == [w.cf for w in program.waypoints if w.cf]


def test_tilts_turn_only_about_the_axes_the_cf_allows():
    # e-f of task A (edge along x on the floor): about the edge and the floor's normal
    e_f = allowed_axes(tilt_matrix((16, 0, 0)), [0], HALF)
    assert e_f.shape == (2, 3)
    assert np.allclose(np.abs(e_f) @ np.array([0.0, 1.0, 0.0]), 0.0, atol=1e-9)
    # a face on the floor: about the normal only; 2f-2f: none; a vertex: any
    assert np.allclose(np.abs(allowed_axes(np.eye(3), [0], HALF)), [[0, 0, 1]], atol=1e-9)
    assert allowed_axes(np.eye(3), [0, 1], HALF).shape == (0, 3)
    assert allowed_axes(tilt_matrix((12, -14, 0)), [0], HALF).shape == (3, 3)
    # the tilts of 2f-2f and 3f-3f (carried over from f-f) stay as written
    task = load_task('A')
    program, draw = draw_program(task, 5)
    assert program.waypoints[9].tilt_deg == task.waypoints[9].tilt_deg
    assert 9 not in draw.tilt_changes_deg
    old, new, n_axes = draw.tilt_changes_deg[7]        # ef-2f: about the vertical only
    assert n_axes == 1 and abs(new[0]) < 1e-9 and abs(new[1]) < 1e-9
    assert abs(new[2] - 15.0) <= 5.0


def test_euler_from_matrix_inverts_tilt_matrix():
    for angles in ((12.0, -14.0, 0.0), (3.0, 40.0, -170.0), (0.0, 0.0, 15.0)):
        assert np.allclose(euler_from_matrix(tilt_matrix(angles)), angles, atol=1e-9)


def test_shuffle_reorders_whole_visits_from_free_space_to_free_space():
    task = load_task('A')
    blocks = visits(task.waypoints)
    assert [b[-1] for b in blocks] == [3, 6, 15]
    orders = set()
    for seed in range(12):
        program, draw = draw_program(task, seed, {'shuffle': True})
        orders.add(draw.order)
        assert sorted(program.sequence) == sorted(task.sequence)
        assert program.waypoints[-1].cf == 'fs' and program.sequence[0] == 'fs'
        # a moved visit starts from its own full state
        first = program.waypoints[1]
        assert set(first.gap_m) | set(first.press_n) == {'floor', 'wall_x', 'wall_y'}
    assert len(orders) > 1


def test_a_draw_that_cannot_hold_its_cf_is_an_error_naming_the_waypoint():
    # an edge on the floor tilted by 2 deg: its next vertex is 2.4 mm up, below the 3-mm
    # margin whatever tilt within +-0.2 deg is drawn
    data = {'name': 'x', 'waypoints': [
        {'cf': 'fs', 'gap_m': {'floor': 0.05, 'wall_x': 0.05, 'wall_y': 0.05},
         'tilt_deg': [2, 0, 0], 'hold_s': 1.0},
        {'cf': 'e-f', 'press_n': {'floor': 10}, 'move_s': 1.0, 'hold_s': 1.0}]}
    with pytest.raises(TaskError, match=r'waypoint 1 \(cf e-f\): no tilt within \+-0.2 deg about '
                                        r'the 2 axes it allows keeps its CF in 6 draws'):
        draw_program(parse_task(data, 'x.yaml'), 1, {'tilt_deg': 0.2, 'max_redraws': 5})
    task = load_task('A')
    # a margin no tilt of v-f can keep
    with pytest.raises(TaskError, match=r'waypoint 2 \(cf v-f\): no tilt'):
        draw_program(task, 1, {'min_margin_m': 0.04, 'max_redraws': 3})


def test_a_draw_beyond_what_the_arm_can_press_or_reach_is_an_error_naming_the_waypoint():
    data = {'name': 'x', 'waypoints': [
        {'cf': 'fs', 'gap_m': {'floor': 0.45, 'wall_x': 0.05, 'wall_y': 0.05},
         'tilt_deg': [0, 0, 0], 'hold_s': 1.0},
        {'cf': 'f-f', 'press_n': {'floor': 900}, 'move_s': 1.0, 'hold_s': 1.0}]}
    task = parse_task(data, 'x.yaml')
    with pytest.raises(TaskError, match=r'waypoint 1 \(cf f-f\): press on floor 900 N x1.2.* is '
                                        r'more than the arm presses with \(1000 N\)'):
        draw_program(task, 1, {'force_scale': [1.2, 1.3], 'gap_scale': [1.0, 1.05]})
    with pytest.raises(TaskError, match=r"waypoint 0 \(cf fs\): gap from floor 0.45 m x1.2.* "
                                        r"leaves the arm's workspace"):
        draw_program(task, 1, {'force_scale': [0.7, 1.0], 'gap_scale': [1.2, 1.25]})


@pytest.mark.parametrize('program, message', [
    ({'force_scale': [1.3, 0.7]}, r'force_scale must be a range'),
    ({'force_scale': [0.0, 1.3]}, r'force_scale'),
    ({'tilt_deg': 90}, r'tilt_deg'),
    ({'shuffle': 'yes'}, r'shuffle'),
    ({'tilts': 5}, r'tilts'),
])
def test_a_bad_program_mapping_in_a_task_file_is_a_clear_error(program, message):
    data = {'name': 'x', 'program': program, 'waypoints': [
        {'cf': 'fs', 'gap_m': {'floor': 0.05, 'wall_x': 0.05, 'wall_y': 0.05},
         'tilt_deg': [0, 0, 0], 'hold_s': 1.0}]}
    with pytest.raises(TaskError, match=message):
        parse_task(data, 'bad.yaml')


def test_a_task_that_does_not_hold_its_cf_as_written_has_no_program():
    data = {'name': 'x', 'waypoints': [
        {'cf': 'fs', 'gap_m': {'floor': 0.05, 'wall_x': 0.05, 'wall_y': 0.05},
         'tilt_deg': [0, 0, 0], 'hold_s': 1.0},
        {'cf': 'v-f', 'press_n': {'floor': 10}, 'move_s': 1.0, 'hold_s': 1.0}]}
    with pytest.raises(TaskError, match=r'waypoint 1 \(cf v-f\) does not hold its CF as written'
                                        r' \(its nominal pose gives f-f\)'):
        draw_program(parse_task(data, 'x.yaml'), 1)


def test_the_task_file_program_mapping_and_the_options_set_the_ranges():
    task = load_task('B')
    fixed = draw_program(dataclasses.replace(task, program={'force_scale': [1.0, 1.0],
                                                            'tilt_deg': 0.0}), 3)[0]
    for old, new in zip(task.waypoints, fixed.waypoints):
        assert old.press_n == new.press_n and old.tilt_deg == new.tilt_deg
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(['--out', 'x', '--program-seed', '4', '--program-force-scale',
                              '0.9,1.1', '--program-tilt-deg', '2'])
    assert program_overrides(args) == {'force_scale': [0.9, 1.1], 'gap_scale': None,
                                       'tilt_deg': 2.0, 'shuffle': None}
    with pytest.raises(SystemExit):
        parser.parse_args(['--out', 'x', '--program-force-scale', '0.9'])


def test_labelled_sequence_drops_transitions_and_blips():
    runs = [('fs', 449), ('v-f', 380), ('other', 3), ('fs', 470), ('f-f', 6), ('ef-2f', 396)]
    assert labelled_sequence(runs) == ('fs', 'v-f', 'fs', 'ef-2f')


def test_a_sequence_problem_names_the_visit_and_the_waypoint():
    runs = [('fs', 400), ('f-f', 25), ('ef-2f', 396), ('f-f', 499), ('fs', 200)]
    waypoints = [0, 7, 8, 9, 10]
    assert sequence_problem(runs[:1] + runs[2:], [0, 8, 9, 10],
                            ('fs', 'ef-2f', 'f-f', 'fs')) is None
    problem = sequence_problem(runs, waypoints, ('fs', 'ef-2f', 'f-f', 'fs'))
    assert problem.startswith('f-f for 25 samples while moving to or holding waypoint 7, '
                              'where the program expects ef-2f')
    assert 'never held' in sequence_problem(runs[:1], [0], ('fs', 'v-f'))


def test_a_drawn_program_runs_in_pybullet_and_holds_its_cfs(tmp_path):
    from cf_sim_bridge.record import simulate_to_bag
    stats = simulate_to_bag('short', 1, tmp_path / 'run', program_seed=2,
                            program={'shuffle': True})
    assert stats.program and stats.program[0].startswith('program seed 2: another program')
    assert stats.expected_sequence == draw_program(load_task('short'), 2,
                                                   {'shuffle': True})[0].sequence
    assert stats.sequence_problem is None
    assert stats.labelled_sequence == stats.expected_sequence
    assert not stats.mismatches
