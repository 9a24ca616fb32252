"""The batch engine: every run equals its single run bit for bit; failures are flagged."""

from __future__ import annotations

import numpy as np
import pytest

import ehakit as ek
from ehakit.metrics import INDEXES
from ehakit.sim.batch import BatchResult, RunSpec, simulate_batch
from ehakit.sim.kernel import COL, FULL_COLUMNS, LANES

COLUMNS = ["run", "controller", "scenario", "seed", "diverged", "diverge_time", "reason"]


def _short(name: str, duration: float, window: float, **over) -> ek.Scenario:
    return ek.load_scenario(name).with_overrides(
        {"duration": duration, "eval_window": window, **over}
    )


@pytest.fixture(scope="module")
def mixed_runs() -> list[RunSpec]:
    """More runs than one lane group, differing in everything a batch may vary."""
    rig = ek.load_rig()
    fast = _short("fast-light", 0.6, 0.3)
    slow = _short("slow-light", 0.6, 0.2)  # same length, other window and reference
    long = _short("slow-heavy", 0.8, 0.4)  # another sample count: its own group
    # Same length and window as ``fast``, another reference: lanes of one group that do
    # not share their reference.
    smaller = _short("fast-light", 0.6, 0.3, **{"reference.amplitude_deg": 12.0})
    noisy = rig.with_overrides({"sensor.noise_std": 2e-4})
    return [
        RunSpec(ek.make_controller("esmobc"), fast, rig, 0),
        RunSpec(ek.make_controller("esmobc"), smaller, rig, 0),
        RunSpec(ek.make_controller("pid"), fast, rig, 0),
        RunSpec(ek.make_controller("stw"), slow, rig, 0),
        RunSpec(ek.make_controller("pidvff"), slow, noisy, 3),
        RunSpec(ek.make_controller("esmobc", k1=95.0), fast, noisy, 7),
        RunSpec(ek.make_controller("esmobc"), fast, noisy, 8),
        RunSpec(ek.make_controller("esmobc"), fast, rig.with_overrides({"plant.Af": 14.0}), 0),
        RunSpec(
            ek.make_controller("esmobc"),
            fast,
            rig.with_overrides({"plant.beta": 1.2e9, "plant.Ct": 5e-12, "plant.Ja": 0.27}),
            0,
        ),
        RunSpec(
            ek.make_controller("pid"),
            fast,
            rig.with_overrides({"plant.motor_time_constant": 0.002}),  # the lagged-motor path
            0,
        ),
        RunSpec(
            ek.make_controller("pid"), fast, rig.with_overrides({"sensor.delay_samples": 2}), 0
        ),
        RunSpec(ek.make_controller("esmobc", **{"observer.substeps": 5}), slow, rig, 0),
        RunSpec(ek.make_controller("esmobc"), long, rig, 0),
        RunSpec(ek.make_controller("stw"), long, noisy, 1),
    ]


@pytest.fixture(scope="module")
def batch(mixed_runs) -> BatchResult:
    return simulate_batch(mixed_runs, keep_logs=True)


def test_the_runs_span_several_lane_groups(mixed_runs):
    assert len(mixed_runs) > LANES


def test_table_has_one_row_per_run_in_order_with_the_stated_columns(batch, mixed_runs):
    table = batch.table
    assert list(table.columns) == COLUMNS + list(INDEXES)
    assert list(table["run"]) == list(range(len(mixed_runs)))
    assert list(table["controller"]) == [r.controller.name for r in mixed_runs]
    assert list(table["scenario"]) == [r.scenario.name for r in mixed_runs]
    assert list(table["seed"]) == [r.seed for r in mixed_runs]
    assert not table["diverged"].any()
    assert table["diverge_time"].isna().all()
    assert (table["reason"] == "").all()


def test_every_index_and_log_equals_the_single_run_bit_for_bit(batch, mixed_runs):
    for i, spec in enumerate(mixed_runs):
        single = ek.simulate(spec.controller, spec.scenario, spec.rig, spec.seed)
        assert batch.logs[i].shape == single.log.shape
        assert np.array_equal(batch.logs[i], single.log), f"run {i} log differs"
        row = batch.table.iloc[i]
        for name, value in single.metrics().items():
            assert row[name] == value, f"run {i} {name}: {row[name]!r} != {value!r}"


def test_indexes_without_logs_equal_those_with_logs(batch, mixed_runs):
    lean = simulate_batch(mixed_runs, workers=1)
    assert lean.logs is None
    for name in INDEXES:
        assert np.array_equal(lean.table[name].to_numpy(), batch.table[name].to_numpy())


def test_a_reduction_sees_the_logs_index_window_in_both_modes(batch, mixed_runs):
    """reduce= sees what the indexes reduce: e1, u, u_drive over the index window (lean),
    or the full log from sample 0 (keep_logs); the same numbers either way."""
    from ehakit.comparison.members import ENVELOPE_COLUMNS, envelope_picks, envelope_reduction

    seen: dict[int, np.ndarray] = {}  # id(spec) -> its index window, per batch

    def window_of_each_run(window):
        for j, spec in enumerate(window.runs):
            start = spec.scenario.eval_start(window.sample_time) - int(window.first_sample[j])
            if "e1" in window.columns:
                cols = [window.columns[k][j, start:] for k in ("e1", "u", "u_drive")]
            else:
                c = window.columns
                cols = [c["theta"][j, start:] - c["ref"][j, start:], c["u"][j, start:],
                        c["u_drive"][j, start:]]  # fmt: skip
            seen[id(spec)] = np.stack(cols, axis=-1)
        return {"first": window.columns["u"][:, 0]}

    lean = simulate_batch(mixed_runs, reduce=window_of_each_run)
    from_lean = dict(seen)
    both = simulate_batch(mixed_runs[:3], keep_logs=True, reduce=window_of_each_run)
    assert lean.logs is None and "first" in lean.table and "first" in both.table
    env = simulate_batch(mixed_runs, reduce=envelope_reduction).table[list(ENVELOPE_COLUMNS)]
    for i, spec in enumerate(mixed_runs):
        log = batch.logs[i]
        start = spec.scenario.eval_start(spec.rig.timing.sample_time)
        want = np.stack(
            [log[start:, COL["theta"]] - log[start:, COL["ref"]], log[start:, COL["u"]],
             log[start:, COL["u_drive"]]], axis=-1,
        )  # fmt: skip
        assert np.array_equal(from_lean[id(spec)], want), f"run {i}"
        if i < 3:
            assert np.array_equal(seen[id(spec)], want), f"run {i} (full logs)"
        e1_deg = np.degrees(want[envelope_picks(want.shape[0]), 0])
        assert np.array_equal(env.iloc[i].to_numpy(), e1_deg), f"run {i}"


def test_a_diverging_run_is_flagged_with_its_time_and_reason_not_raised():
    rig = ek.load_rig()
    # One RK4 step per 50 ms sample is far outside RK4's stability region for this plant.
    unstable = rig.with_overrides({"timing.sample_time": 0.05, "timing.substeps": 1})
    scen = _short("slow-light", 2.0, 1.0)
    good = _short("fast-light", 0.5, 0.2)
    runs = [
        RunSpec(ek.make_controller("esmobc"), good, rig, 0),
        RunSpec(ek.make_controller("pid"), scen, unstable, 0),
        RunSpec(ek.make_controller("pid"), good, rig, 0),
    ]
    from ehakit.sim.run import execute, prepare  # ek.simulate would refuse it up front

    with pytest.raises(ek.SimulationError) as info:
        execute(prepare(runs[1].controller, runs[1].scenario, runs[1].rig))
    result = simulate_batch(runs, keep_logs=True)
    row = result.table.iloc[1]
    assert bool(row["diverged"])
    assert row["diverge_time"] == pytest.approx(info.value.time)
    assert row["reason"] == info.value.reason
    assert all(np.isnan(row[name]) for name in INDEXES)
    n_rows = round(info.value.time / unstable.timing.sample_time)
    assert result.logs[1].shape == (n_rows, len(FULL_COLUMNS))
    # The runs beside it are untouched.
    for i in (0, 2):
        assert not result.table.iloc[i]["diverged"]
        single = ek.simulate(runs[i].controller, runs[i].scenario, runs[i].rig)
        assert np.array_equal(result.logs[i], single.log)


def test_progress_counts_up_to_the_number_of_runs(mixed_runs):
    seen: list[int] = []
    simulate_batch(mixed_runs[:5], progress=seen.append)
    assert seen == sorted(seen)
    assert seen[-1] == 5


def test_an_empty_batch_gives_an_empty_table():
    result = simulate_batch([])
    assert len(result.table) == 0
    assert list(result.table.columns) == COLUMNS + list(INDEXES)
