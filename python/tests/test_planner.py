"""The planner from Python: seeded and deterministic, a Python cost called once per cycle with
the whole `[K, N, 6]` batch, the GIL released while a cycle runs, the kinematic planner
driving the simulator to a goal, and the GPU-resident cycle agreeing with the host loop."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

import vertiformer as vf
from conftest import gpu_engine


def start_of(m: vf.ElevationMap):
    (s, g) = m.pairs[0]
    return (s[0], s[1], math.atan2(g[1] - s[1], g[0] - s[0])), g


def test_the_same_seed_gives_the_same_plan_and_another_seed_another(bundled, world7) -> None:
    start, goal = start_of(world7)
    plans = []
    for seed in (5, 5, 6):
        p = vf.Planner(bundled, world7, goal, params={"samples": 64, "seed": seed})
        s = p.state_at_rest(start)
        plans.append([p.plan(s) for _ in range(2)])
    a, b, c = plans
    for x, y in zip(a, b):
        assert x.control == y.control and x.costs.tobytes() == y.costs.tobytes()
    assert a[1].control != c[1].control


def test_a_plan_holds_what_the_cycle_made(bundled, world7) -> None:
    start, goal = start_of(world7)
    p = vf.Planner(bundled, world7, goal, params={"samples": 32, "horizon": 9, "keep_trajectories": True})
    assert p.window == (6, 16) and p.residency == "host"
    r = p.plan(p.state_at_rest(start))
    assert r.nominal.shape == (9, 2) and r.costs.shape == (32,)
    assert r.rollouts.shape == (32, 9, 6) and r.controls.shape == (32, 9, 2)
    assert r.control == pytest.approx(tuple(r.nominal[0]))
    assert r.best_cost == pytest.approx(float(r.costs[r.best])) and r.best_cost == pytest.approx(float(np.nanmin(r.costs)))
    assert 1.0 <= r.effective_samples <= 32.0
    assert r.timing["total_ms"] > 0
    # The warm start: the next cycle samples around the plan's nominal shifted by one step.
    np.testing.assert_array_equal(p.nominal[:-1], r.nominal[1:])


def test_a_python_cost_is_called_once_per_cycle_with_the_whole_batch(bundled, world7) -> None:
    start, goal = start_of(world7)
    calls = []

    def cost(poses, controls):
        calls.append((poses.shape, controls.shape, poses.dtype))
        # The goal distance of the last pose, in NumPy: a sequence that ends nearer costs less.
        return np.hypot(poses[:, -1, 0] - goal[0], poses[:, -1, 1] - goal[1])

    p = vf.Planner(bundled, world7, goal, params={"samples": 48, "keep_trajectories": True}, cost=cost)
    s = p.state_at_rest(start)
    r = p.plan(s)
    r2 = p.plan(s)
    assert calls == [((48, 18, 6), (48, 18, 2), np.float32)] * 2
    # The costs are the callable's, of the rollouts the plan reports.
    want = np.hypot(r.rollouts[:, -1, 0] - goal[0], r.rollouts[:, -1, 1] - goal[1])
    np.testing.assert_allclose(r.costs, want, rtol=1e-6)
    assert r2.best_cost <= float(np.max(r2.costs))


def counted_mid_call(work) -> bool:
    """Whether a Python thread ran inside the call `work()` (its middle 80 %). A call that holds
    the GIL stops every other Python thread from its first to its last instruction (a C call
    is never interrupted by the switch interval), so the thread can only have run before or
    after it; a call that releases the GIL lets it run throughout."""
    stamps = []
    done = threading.Event()

    def count():
        n = 0
        while not done.is_set():
            n += 1
            if n % 16 == 0:
                stamps.append(time.perf_counter())

    t = threading.Thread(target=count)
    t.start()
    time.sleep(0.02)
    began = time.perf_counter()
    work()
    ended = time.perf_counter()
    done.set()
    t.join()
    margin = (ended - began) / 10
    return any(began + margin < s < ended - margin for s in stamps)


def test_the_gil_is_released_while_a_cycle_a_forward_and_a_simulation_run(bundled, world7) -> None:
    start, goal = start_of(world7)
    p = vf.Planner(bundled, world7, goal, params={"samples": 256})
    s = p.state_at_rest(start)
    c = bundled.config
    T, P, S = c["history_len"], c["pred_len"], c["patch_size"]
    h = (np.zeros((512, T, S, S), np.float32), np.zeros((512, T, 2), np.float32), np.zeros((512, T, 6), np.float32))
    fa = np.full((512, P, 2), 0.5, np.float32)
    sim = vf.Simulator(world7, start, goal=goal)
    for work in (lambda: p.plan(s), lambda: bundled.forward(*h, future_actions=fa), lambda: sim.step((0.5, 0.0))):
        # A held GIL fails every try; three tries absorb a scheduler that left the counting
        # thread off the CPU for a whole short call (a simulation step is about 15 ms).
        assert any(counted_mid_call(work) for _ in range(3))


def test_the_kinematic_planner_drives_the_simulator_to_a_goal_on_flat_ground() -> None:
    m = vf.ElevationMap.from_array(np.zeros((101, 151), np.float32), 0.02, origin=(-1.5, -1.0))
    sim = vf.Simulator(m, (-1.0, 0.0, 0.0), goal=(0.9, 0.3), time_limit=40.0)
    p = vf.Planner(vf.Kinematic(), m, (0.9, 0.3), params={"samples": 128, "seed": 1})
    event = None
    while event is None:
        event = sim.step(p.plan(sim.state).control)
    assert event == "goal", (event, sim.pose)
    assert sim.events == [(sim.steps, pytest.approx(sim.time), "goal")]


def test_predict_rolls_a_sequence_out_as_the_cycle_rolled_its_candidates(bundled, world7) -> None:
    start, goal = start_of(world7)
    p = vf.Planner(bundled, world7, goal, params={"samples": 16, "keep_trajectories": True})
    s = p.state_at_rest(start)
    r = p.plan(s)
    for k in (0, 7):
        poses = p.predict(s, np.ascontiguousarray(r.controls[k]))
        assert poses.shape == (18, 6)
        # One candidate alone against the same candidate among 16: the same model and
        # integration, another batch in the GEMMs (their blocking may change the rounding).
        np.testing.assert_allclose(poses, r.rollouts[k], rtol=0, atol=1e-4)
    # Forward at 0.6 m/s, the first step moves the robot ahead along its heading.
    poses = p.predict(s, np.tile(np.array([[0.6, 0.0]], np.float32), (3, 1)))
    ahead = (poses[0, 0] - start[0]) * math.cos(start[2]) + (poses[0, 1] - start[1]) * math.sin(start[2])
    assert 0.02 < ahead < 0.4, ahead


def test_the_resident_cycle_on_the_gpu_agrees_with_the_cpu_host_loop(bundled, world7) -> None:
    engine = gpu_engine()
    start, goal = start_of(world7)
    # As tests/gpu_planner.rs: the same noise and f32 formulas, another GEMM and reduction
    # order, so costs within 1e-4 relative and the first control within 1e-4; the clearance
    # term is off (it moves a cost by 500x the terrain's slope times a pose's 1e-4 difference).
    params, cost = {"samples": 64, "seed": 2}, {"clearance": 0.0}
    cpu = vf.Planner(bundled, world7, goal, params=params, cost=cost, residency="host")
    gpu = vf.Planner(engine, world7, goal, params=params, cost=cost, residency="resident")
    assert (cpu.residency, gpu.residency) == ("host", "resident")
    s = cpu.state_at_rest(start)
    for _ in range(2):
        a, b = cpu.plan(s), gpu.plan(s)
        scale = np.maximum(np.abs(a.costs), 1.0)
        assert np.all(np.abs(b.costs - a.costs) <= 1e-4 * scale), np.max(np.abs(b.costs - a.costs) / scale)
        assert b.best == a.best
        assert b.control == pytest.approx(a.control, abs=1e-4)


def test_a_python_loop_of_plan_adds_under_two_percent_to_the_rust_cycle(bundled, world7) -> None:
    # The bound, in process: each call timed around `plan` against the library's own
    # clock inside the same call (`timing["total_ms"]`); the difference is the binding's work
    # (argument checks, the GIL, the result's arrays), about 0.07 ms against a cycle of about
    # 250 ms here (examples/python/bench.py measures it at K = 1000 beside the CLI).
    start, goal = start_of(world7)
    p = vf.Planner(bundled, world7, goal, params={"samples": 256})
    s = p.state_at_rest(start)
    p.plan(s)
    wall, rust = [], []
    for _ in range(5):
        t = time.perf_counter()
        r = p.plan(s)
        wall.append((time.perf_counter() - t) * 1e3)
        rust.append(r.timing["total_ms"])
    over = sorted(w - x for w, x in zip(wall, rust))[2]
    assert over < 0.02 * sorted(rust)[2], (over, rust)
