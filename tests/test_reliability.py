"""Reliability: bad input on every command, the output-folder rule, pre-run checks.

The battery runs the real entry point (:func:`ehakit.cli.main`) in-process: for every case
the exit code, exactly one ``error:`` line, no traceback, and a hash of the whole working
folder (the user's notes, subfolders, files) before and after: nothing lost or changed.
"""

from __future__ import annotations

import json
import math
import re
import shlex
import tracemalloc
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest

import ehakit as ek
from core_helpers import tree_hash
from ehakit.cli import main
from ehakit.outdir import MANIFEST, OutputFolderError, check_output, output_folder, write_text
from ehakit.params.presets import load_rig
from ehakit.scenario import load_scenario
from ehakit.sim.preflight import (
    MEMORY_LIMIT,
    PreflightError,
    check_observer,
    check_run,
    rk4_bound,
    run_bytes,
)

SPEC = """\
[montecarlo]
name = "tiny"
controllers = ["pid"]
scenarios = ["fast-light"]
runs = 4
seed = 1
chunk_size = 2
keep_worst = 1

[parameters]
"plant.beta" = { dist = "uniform", percent = 20 }
"scenario.duration" = 0.5
"scenario.eval_window" = 0.25
"""
SIM = ["simulate", "-c", "pid", "-s", "fast-light"]
RUN = ["run", "-c", "pid", "-s", "fast-light", "--hardware", "udp://127.0.0.1:9"]


def run_cli(capsys, *args: str) -> tuple[int, str, str]:
    """Exit code, stdout, stderr of ``ehakit ARGS`` through the console-script entry point."""
    with pytest.raises(SystemExit) as info:
        main(list(args))
    captured = capsys.readouterr()
    code = info.value.code
    return (0 if code is None else int(code)), captured.out, captured.err


ROGUE = '''\
from dataclasses import dataclass
from typing import ClassVar

import ehakit as ek


def rogue_step(settings, model, memory, estimate, truth, y, r, rd, rdd, ts, v):
    memory[0] += 1.0
    u = settings[1] * (r - y) + settings[2] * rd
    if settings[4] > 0.0 and memory[0] > settings[5]:
        slot = 2 + int(settings[4])  # settings[4] slots past the last one
        if settings[3] > 0.5:
            u += memory[slot]  # reads past
        else:
            memory[slot] = y  # writes past
    memory[1] = u
    return min(max(u, -settings[0]), settings[0])


@dataclass(frozen=True)
class Rogue(ek.Controller):
    """P + feed-forward that can index past its memory (a test plug-in)."""

    name: ClassVar[str] = "rogue"
    memory_size: ClassVar[int] = 3
    step = staticmethod(rogue_step)
    observer: ek.Observer | None = None
    Kp: float = ek.spec(2.25e3, 0, 1e7, "1/s", "angle gain")
    Kv: float = ek.spec(115.0, 0, 1e5, "-", "rate feed-forward gain")
    read: float = ek.spec(0.0, 0, 1, "-", "1: read past instead of writing")
    past: float = ek.spec(0.0, 0, 1e4, "-", "slots past the last memory slot (0: none)")
    after: float = ek.spec(100.0, 0, 1e9, "-", "samples before it does")
'''
# Steps that raise, return None or break the plain-Python contract (exit 2, never 3).
BAD_STEPS = {
    "raises.py": ("raise RuntimeError('lost')", "its step raised RuntimeError: lost"),
    "returns_none.py": ("return None", "returns None on some path"),
}
PLUGIN = '''\
from dataclasses import dataclass
from typing import ClassVar

import ehakit as ek


def step(settings, model, memory, estimate, truth, y, r, rd, rdd, ts, v):
    if y > 0.2:
        BODY
    return 2000.0 * (r - y)


@dataclass(frozen=True)
class Bad(ek.Controller):
    """A test plug-in."""

    name: ClassVar[str] = "NAME"
    step = staticmethod(step)
    observer: ek.Observer | None = None
'''
PYTHON_PLUGIN = '''\
from dataclasses import dataclass
from typing import ClassVar

import ehakit as ek


@dataclass(frozen=True)
class Proto(ek.PythonController):
    """A plain-Python test controller."""

    name: ClassVar[str] = "proto"

    def init(self, y0):
        return 0.0

    def update(self, state, y, ref, ts):  # no truth: the engine passes five arguments
        return 2000.0 * (ref[0] - y), state
'''


NYQUIST = {
    "tone700.toml": 'kind = "multisine"\nfrequencies_hz = [0.1, 700.0]\n'
    "amplitudes_deg = [5.0, 0.1]\nphases = [0.0, 0.0]\n",
    "chirp.toml": 'kind = "chirp"\nf0_hz = 1.0\nf1_hz = 400.0\nsweep_s = 1.0\n',  # 799 Hz at 2 s
    "steps.toml": 'kind = "prbs"\ntimes_s = [0.5]\nlevels_deg = [5.0]\ntransition_s = 5e-4\n',
}


@pytest.fixture(scope="session")
def plugin_files(tmp_path_factory) -> Path:
    """The test plug-ins, written once: a plug-in's identity is its resolved file, so every
    workspace links to these (two files declaring one name would be a name clash)."""
    root = tmp_path_factory.mktemp("plugins")
    (root / "rogue.py").write_text(ROGUE)
    for name, (body, _) in BAD_STEPS.items():
        (root / name).write_text(
            PLUGIN.replace("BODY", body).replace("NAME", name[:-3].replace("_", "-"))
        )
    (root / "proto.py").write_text(PYTHON_PLUGIN)
    (root / "clash.py").write_text(PLUGIN.replace("BODY", "pass").replace("NAME", "adrc"))
    return root


@pytest.fixture
def workspace(tmp_path, monkeypatch, plugin_files):
    """A working folder with a user's results folder, a plain file and hostile inputs."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("DASK_SCHEDULER_ADDRESS", raising=False)
    user = tmp_path / "user"
    (user / "sub").mkdir(parents=True)
    (user / "notes.txt").write_text("my notes\n")
    (user / "sub" / "data.csv").write_text("1,2\n")
    (tmp_path / "file.txt").write_text("a file\n")
    (tmp_path / "junk.toml").write_bytes(bytes(range(256)) * 3)
    (tmp_path / "empty.toml").write_text("# nothing\n")
    (tmp_path / "dir.toml").mkdir()
    (tmp_path / "spec.toml").write_text(SPEC)
    (tmp_path / "huge.toml").write_text(SPEC.replace("runs = 4", "runs = 1000000000"))
    (tmp_path / "bad.toml").write_text("[plant\nAf = \n")
    (tmp_path / "exits.py").write_text("import sys\nsys.exit(0)\n")  # a plug-in that exits
    write_bad_logs(tmp_path)
    _hostile_ensembles(tmp_path)
    # References above the controller's Nyquist frequency (1/(2 Ts) = 500 Hz), every kind.
    for name, ref in NYQUIST.items():
        (tmp_path / name).write_text(f"duration = 2.0\neval_window = 1.0\n[reference]\n{ref}")
    for plugin in plugin_files.iterdir():
        (tmp_path / plugin.name).symlink_to(plugin)
    return tmp_path


def write_bad_logs(folder: Path) -> None:
    """Logs ``identify`` must refuse (issue 20): 3 s of a moving shaft at 1 kHz, spoiled."""
    t = np.arange(3000) * 1e-3
    y = 0.6 + 0.1 * np.sin(2 * np.pi * 0.7 * t)
    u = 0.1 * 2 * np.pi * 0.7 * np.cos(2 * np.pi * 0.7 * t) / 2.64e-3  # the flow that moves it

    def write(name, cols, header="t,u,y", cut=None):
        text = header + "\n" + "".join(",".join(f"{v:.9g}" for v in row) + "\n" for row in cols)
        (folder / name).write_text(text if cut is None else text[:cut])

    good = np.column_stack([t, u, y])
    write("log-ms.csv", np.column_stack([t * 1e3, u, y]))  # time in ms: was 'internal error'
    write("log-still.csv", np.column_stack([t, 0 * u, 0 * y + 0.6]))  # was Af = 71 'identifiable'
    write("log-reversed.csv", np.column_stack([t, -u, y]))  # u's sign reversed
    write("log-truncated.csv", good, cut=-7)  # the file ends inside its last row
    nan = good.copy()
    nan[1234, 2] = np.nan
    write("log-nan.csv", nan)


def _hostile_ensembles(folder: Path) -> None:
    """Parquet files that are not usable ensembles: no ehakit metadata; a member with an
    unknown rig key; one with a leakage outside its range; a base that is no preset."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from ehakit.evidence import Ensemble, Member, save_ensemble

    pq.write_table(pa.table({"member": ["a"], "weight": [1.0]}), folder / "plain.parquet")
    for name, overrides, base in (
        ("unknown-key", {"plant.nosuch": 1.0}, "table1"),
        ("out-of-range", {"plant.Ct": -1.0}, "table1"),
        ("bad-base", {"plant.Ct": 1e-13}, "nosuch-preset"),
    ):
        ens = Ensemble(members=(Member("m0", overrides),), base=base)
        save_ensemble(ens, folder / f"{name}.parquet")


BATTERY = {
    # reproduce
    "reproduce-out-is-a-file": ["reproduce", "--out", "file.txt"],
    "reproduce-out-under-a-file": ["reproduce", "--out", "file.txt/sub"],
    "reproduce-out-not-empty": ["reproduce", "--out", "user"],
    "reproduce-rig-empty": ["reproduce", "--out", "new", "--rig", "empty.toml"],
    "reproduce-rig-binary": ["reproduce", "--out", "new", "--rig", "junk.toml"],
    "reproduce-rig-folder": ["reproduce", "--out", "new", "--rig", "dir.toml"],
    "reproduce-rig-missing": ["reproduce", "--out", "new", "--rig", "nosuch.toml"],
    "reproduce-rig-bad-toml": ["reproduce", "--out", "new", "--rig", "bad.toml"],
    "reproduce-gains-binary": ["reproduce", "--out", "new", "--gains", "junk.toml"],
    "reproduce-bad-option": ["reproduce", "--out", "new", "--seed", "x"],
    "reproduce-ensemble-missing": ["reproduce", "--out", "new", "--ensemble", "nosuch.parquet"],
    "reproduce-ensemble-unknown-name": ["reproduce", "--out", "new", "--ensemble", "nosuch"],
    "reproduce-ensemble-binary": ["reproduce", "--out", "new", "--ensemble", "junk.toml"],
    "reproduce-ensemble-folder": ["reproduce", "--out", "new", "--ensemble", "dir.toml"],
    "reproduce-ensemble-empty": ["reproduce", "--out", "new", "--ensemble", ""],
    "reproduce-ensemble-no-metadata": ["reproduce", "--out", "new", "--ensemble", "plain.parquet"],
    "reproduce-ensemble-unknown-key": [
        "reproduce",
        "--out",
        "new",
        "--ensemble",
        "unknown-key.parquet",
    ],
    "reproduce-ensemble-out-of-range": [
        "reproduce",
        "--out",
        "new",
        "--ensemble",
        "out-of-range.parquet",
    ],
    "reproduce-ensemble-bad-base": ["reproduce", "--out", "new", "--ensemble", "bad-base.parquet"],
    # simulate
    "simulate-memory": [*SIM, "--set", "scenario.duration=100000"],
    "simulate-rk4": [
        "simulate",
        "-c",
        "esmobc",
        "-s",
        "fast-light",
        "--set",
        "plant.beta=1e10",
        "--set",
        "timing.substeps=1",
    ],
    "simulate-nyquist": [*SIM, "--set", "scenario.reference.frequency_hz=600"],
    # starts at 25 - 200 = -175 deg, outside the stroke (the RK4 check took a sqrt of it)
    "simulate-seed-beyond-int64": [*SIM, "--seed", str(2**63)],
    "simulate-start-outside-stroke": [*SIM, "--set", "scenario.reference.amplitude_deg=200"],
    "simulate-set-no-value": [*SIM, "--set", "plant.Af"],
    "simulate-set-text": [*SIM, "--set", "plant.Af=abc"],
    "simulate-set-nan": [*SIM, "--set", "plant.Af=nan"],
    "simulate-set-unknown": [*SIM, "--set", "nosuch.x=1"],
    "simulate-set-group": [*SIM, "--set", "controller.observer=3"],
    "simulate-set-range": [*SIM, "--set", "timing.sample_time=-1"],
    "simulate-controller": ["simulate", "-c", "lqr", "-s", "fast-light"],
    "simulate-plugin-exits-at-import": ["simulate", "-c", "exits.py:X", "-s", "fast-light"],
    "simulate-scenario-binary": ["simulate", "-c", "pid", "-s", "junk.toml"],
    "simulate-scenario-folder": ["simulate", "-c", "pid", "-s", "dir.toml"],
    "simulate-csv-users-file": [*SIM, "--csv", "user/notes.txt", "--force"],
    "simulate-csv-folder": [*SIM, "--csv", "user"],
    "simulate-csv-no-folder": [*SIM, "--csv", "nowhere/x.csv"],
    "simulate-rig-empty": [*SIM, "--rig", "empty.toml"],
    "simulate-missing-option": ["simulate", "-c", "pid"],
    "empty-rig": [*SIM, "--rig", ""],  # was the default rig, silently
    "empty-out": ["reproduce", "--out", "", "--force"],  # was the current folder
    "empty-out-equals": ["analyze", "--out=", "--force"],
    # list
    "list-bad-option": ["list", "--bogus"],
    "unknown-command": ["nosuch"],
    # analyze
    "analyze-out-is-a-file": ["analyze", "--out", "file.txt"],
    "analyze-out-not-empty": ["analyze", "--out", "user"],
    "analyze-points": ["analyze", "--out", "new", "--points", "-1"],
    "analyze-points-huge": ["analyze", "--out", "new", "--points", "100000000"],
    "analyze-no-esmo": ["analyze", "--out", "new", "-c", "adrc"],  # was exit 3
    "analyze-q-scale-inf": ["analyze", "--out", "new", "--q-scale", "inf"],
    "analyze-rig-binary": ["analyze", "--out", "new", "--rig", "junk.toml"],
    "analyze-set": ["analyze", "--out", "new", "--set", "controller.k1=-5"],
    # studies
    "montecarlo-spec-binary": ["montecarlo", "junk.toml", "--out", "new"],
    "montecarlo-spec-folder": ["montecarlo", "dir.toml", "--out", "new"],
    "montecarlo-spec-missing": ["montecarlo", "nosuch.toml", "--out", "new"],
    "montecarlo-spec-empty": ["montecarlo", "empty.toml", "--out", "new"],
    "montecarlo-out-is-a-file": ["montecarlo", "spec.toml", "--out", "file.txt"],
    "montecarlo-out-under-a-file": ["montecarlo", "spec.toml", "--out", "file.txt/x"],
    "montecarlo-out-not-empty": ["montecarlo", "spec.toml", "--out", "user"],
    "montecarlo-scheduler": ["montecarlo", "spec.toml", "--out", "new", "--scheduler", "not a url"],
    "montecarlo-resume-nothing": ["montecarlo", "spec.toml", "--out", "new", "--resume"],
    "montecarlo-resume-force": ["montecarlo", "spec.toml", "--out", "new", "--resume", "--force"],
    "sweep-wrong-kind": ["sweep", "spec.toml", "--out", "new"],
    "montecarlo-memory": ["montecarlo", "huge.toml", "--out", "new"],
    # tune
    "tune-budget-below-population": ["tune", "-c", "pid", "--budget", "4", "--out", "new"],
    "tune-controller": ["tune", "-c", "lqr", "--out", "new"],
    "tune-out-is-a-file": ["tune", "-c", "pid", "--out", "file.txt"],
    "tune-out-not-empty": ["tune", "-c", "pid", "--out", "user"],
    "tune-resume-nothing": ["tune", "-c", "pid", "--out", "new", "--resume"],
    "tune-spread": ["tune", "-c", "pid", "--out", "new", "--spread", "5"],
    "tune-popsize": ["tune", "-c", "pid", "--out", "new", "--popsize", "-3"],
    "tune-duration": ["tune", "-c", "pid", "--out", "new", "--tune-duration", "1"],
    "tune-workers": ["tune", "-c", "pid", "--out", "new", "--workers", "0"],
    "calibrate-workers": ["calibrate", "--out", "new", "--workers", "0"],
    "tune-rig-binary": ["tune", "-c", "pid", "--out", "new", "--rig", "junk.toml"],
    # excite (issue 14)
    "excite-tones-zero": ["excite", "--out", "e.toml", "--tones", "0"],  # was 1 tone, exit 0
    "excite-tones-huge": ["excite", "--out", "e.toml", "--tones", "100000000"],  # 800 MB
    "excite-duration-inf": ["excite", "--out", "e.toml", "--duration", "inf"],
    "excite-onto-users-file": ["excite", "--out", "user/notes.txt", "--force"],
    # run (issue 13): checked before OUT is created, nothing listens on the port
    "run-rt-priority": [*RUN, "--out", "r", "--rt-priority", "1000"],  # created OUT first
    "run-pressure-limit-nan": [*RUN, "--out", "r", "--pressure-limit", "nan"],  # trip off
    "run-link-timeout-inf": [*RUN, "--out", "r", "--link-timeout-ms", "inf"],
    # identify (issue 20): bad logs, named by file, column and row, before any work
    "identify-time-in-ms": ["identify", "log-ms.csv", "--out", "new"],
    "identify-no-excitation": ["identify", "log-still.csv", "--out", "new"],
    "identify-reversed-command": ["identify", "log-reversed.csv", "--out", "new"],
    "identify-truncated-file": ["identify", "log-truncated.csv", "--out", "new"],
    "identify-nan-row": ["identify", "log-nan.csv", "--out", "new"],
    "identify-time-unit": ["identify", "log-ms.csv", "--out", "new", "--time-unit", "min"],
    "excite-for-unknown": ["excite", "--out", "e.toml", "--for", "Ct,mass"],
    # calibrate
    "calibrate-out-is-a-file": ["calibrate", "--out", "file.txt"],
    "calibrate-out-not-empty": ["calibrate", "--out", "user"],
    "calibrate-budget": ["calibrate", "--out", "new", "--budget", "huge"],
    "calibrate-evidence": ["calibrate", "--out", "new", "--evidence", "hearsay"],
    "calibrate-evidence-twice": ["calibrate", "--out", "new", "--evidence", "text,text"],
    "calibrate-evidence-empty": ["calibrate", "--out", "new", "--evidence", ","],
    "calibrate-seed-negative": ["calibrate", "--out", "new", "--seed", "-1"],
    "calibrate-resume-and-force": ["calibrate", "--out", "new", "--resume", "--force"],
    "calibrate-params-twice": ["calibrate", "--out", "new", "--params", "plant.Ct,plant.Ct"],
    "calibrate-params": [
        "calibrate",
        "--out",
        "new",
        "--budget",
        "smoke",
        "--params",
        "plant.nosuch",
    ],
}


# Every command that writes refuses `/`, a system folder and an unwritable place before any
# work (reproduce used to run its 12 simulations, then fail without naming --out).
WRITERS = {
    "reproduce": lambda out: ["reproduce", "--out", out],
    "reproduce-force": lambda out: ["reproduce", "--out", out, "--force"],
    "simulate-csv": lambda out: [*SIM, "--csv", f"{out}/log.csv"],
    "analyze": lambda out: ["analyze", "--out", out],
    "montecarlo": lambda out: ["montecarlo", "spec.toml", "--out", out],
    "sweep": lambda out: ["sweep", "spec.toml", "--out", out],
    "tune": lambda out: ["tune", "-c", "pid", "--out", out],
    "calibrate": lambda out: ["calibrate", "--out", out],
    "identify": lambda out: ["identify", "file.txt", "--out", out],
    "excite": lambda out: ["excite", "--out", f"{out}/e.toml"],
    "run": lambda out: [*RUN, "--out", out],
}
for _cmd, _args in WRITERS.items():
    for _where in ("/", "/proc/x", "/usr/ehakit-out"):
        BATTERY[f"{_cmd}-out-{_where.strip('/').split('/')[0] or 'root'}"] = _args(_where)
BATTERY["calibrate-resume-empty"] = ["calibrate", "--out", "user/sub", "--resume"]
# Inputs that passed: every reference kind against Nyquist; an evaluation window of no
# sample; an empty scenario file (ran the default scenario); a held-out set checked only
# after the whole search.
for _name in NYQUIST:
    BATTERY[f"nyquist-{_name[:-5]}"] = ["simulate", "-c", "pid", "-s", _name]
BATTERY["excite-f-max-nyquist"] = ["excite", "--out", "e.toml", "--f-max", "600"]
BATTERY["simulate-eval-window-tiny"] = [*SIM, "--set", "scenario.eval_window=1e-6"]
BATTERY["simulate-scenario-empty"] = ["simulate", "-c", "pid", "-s", "empty.toml"]
BATTERY["tune-holdout-huge"] = ["tune", "-c", "pid", "--out", "new", "--holdout", "1000000000"]
# Plug-ins: a step that indexes outside its memory (1, 5, 8 and 1000 slots past; a read),
# raises, returns None; a plain-Python update of the wrong shape; a name clash with an
# installed plug-in (the file's class says name = "adrc").
SHORT = ["--set", "scenario.duration=1", "--set", "scenario.eval_window=0.5"]
ROGUE_SIM = ["simulate", "-c", "rogue.py:Rogue", "-s", "fast-light", *SHORT]
for _past in (1, 5, 8, 1000):
    BATTERY[f"plugin-writes-{_past}-past"] = [*ROGUE_SIM, "--set", f"controller.past={_past}"]
BATTERY["plugin-reads-past"] = [*ROGUE_SIM, "--set", "controller.past=5",
                                "--set", "controller.read=1"]  # fmt: skip
for _name in BAD_STEPS:
    BATTERY[f"plugin-{_name[:-3]}"] = ["simulate", "-c", f"{_name}:Bad", "-s", "fast-light", *SHORT]
BATTERY["plugin-python-signature"] = ["simulate", "-c", "proto.py:Proto", "-s", "fast-light"]
BATTERY["plugin-name-clash"] = ["simulate", "-c", "clash.py:Bad", "-s", "fast-light"]


@pytest.mark.parametrize("case", sorted(BATTERY))
def test_bad_input_gives_one_error_line_exit_2_and_changes_nothing(case, workspace, capsys):
    before = tree_hash(workspace)
    code, out, err = run_cli(capsys, *BATTERY[case])
    assert code == 2, (case, out, err)
    lines = [line for line in err.splitlines() if line.startswith("error:")]
    assert len(lines) == 1, err
    assert "Traceback" not in out + err
    assert tree_hash(workspace) == before  # nothing created, lost or changed


@pytest.mark.parametrize("past", [1, 5, 8, 1000])
def test_a_plugin_cannot_index_past_its_memory_and_the_error_names_the_slot(
    past, workspace, capsys
):
    """It ran silently 5-6 slots past, segfaulted (exit 139) or exited 0 at 8: the NaN
    canaries covered 4 slots. Now numba's bounds check stops it at the first index out of
    range; the message names the plug-in, the array, the slot and the time."""
    for read in (0, 1):
        code, _, err = run_cli(
            capsys, *ROGUE_SIM, "--set", f"controller.past={past}",
            "--set", f"controller.read={read}",
        )  # fmt: skip
        verb = "read" if read else "wrote"
        assert code == 2, err
        assert f"controller 'rogue': its step {verb} memory[{2 + past}] at t = 0.1000 s" in err
        assert "memory_size = 3" in err and "Traceback" not in err


def test_a_plugin_fault_in_a_batch_leaves_the_other_lanes_bit_identical(workspace):
    """Two lane groups of the same plug-in; run 3 writes 8 slots past (its neighbours in
    the group are runs 2 and 4), run 12 reads 1000 past. The other runs' logs equal their
    single runs bit for bit; the faulting runs are named (or the batch raises)."""
    from ehakit.sim.batch import PLUGIN_FAULT, RunSpec, simulate_batch

    scen = load_scenario("fast-light").with_overrides({"duration": 1.0, "eval_window": 0.5})
    rig = load_rig("default-rig")
    runs = []
    for i in range(16):
        s = {"Kp": 2000.0 + 10 * i, "after": 100.0 + i}
        s.update({3: {"past": 8}, 12: {"past": 1000, "read": 1}}.get(i, {}))
        runs.append(RunSpec(ek.make_controller("rogue.py:Rogue", **s), scen, rig))
    res = simulate_batch(runs, keep_logs=True, on_plugin_fault="flag")
    assert sorted(res.faults) == [3, 12] and PLUGIN_FAULT < 0
    assert "wrote memory[10] at t = 0.1030 s" in res.faults[3]
    assert "read memory[1002] at t = 0.1120 s" in res.faults[12]
    assert res.table["diverged"].tolist() == [i in (3, 12) for i in range(16)]
    for i in (0, 2, 4, 7, 8, 11, 13, 15):
        alone = ek.simulate(runs[i].controller, scen, rig).log
        np.testing.assert_array_equal(res.logs[i], alone)  # bit for bit (NaN = NaN)
    with pytest.raises(ek.PluginError, match=r"run 3 \(rogue, fast-light\).*memory\[10\]"):
        simulate_batch(runs)


def test_a_plugin_fault_on_a_rig_sample_names_the_slot(workspace):
    """Controller.update (the real-time loop's sample) maps the bounds check the same way,
    replaying that one sample in Python; the state passed in is left as it was."""
    rogue = ek.make_controller("rogue.py:Rogue", past=1000, after=0)
    state = rogue.init(0.1)
    before = state.memory.copy()
    with pytest.raises(ek.PluginError, match=r"its step wrote memory\[1002\], outside"):
        rogue.update(state, 0.1, (0.2, 0.0, 0.0), 1e-3)
    np.testing.assert_array_equal(state.memory, before)


@pytest.mark.parametrize("name", sorted(BAD_STEPS))
def test_a_step_that_raises_or_returns_none_is_the_plugins_error(name, workspace, capsys):
    code, _, err = run_cli(capsys, "simulate", "-c", f"{name}:Bad", "-s", "fast-light", *SHORT)
    assert code == 2 and BAD_STEPS[name][1] in err, err
    assert "internal error" not in err and "please report" not in err


def test_plain_python_controllers_are_checked_on_load(workspace, capsys):
    code, _, err = run_cli(capsys, "simulate", "-c", "proto.py:Proto", "-s", "fast-light")
    assert code == 2 and "update(self, state, y, ref, ts)" in err and "truth" in err, err
    with pytest.raises(ek.PluginError, match=r"\(u, state\)"):

        @dataclass(frozen=True)
        class Shape(ek.PythonController):
            """Returns the command alone."""

            name: ClassVar[str] = "shape-test"

            def init(self, y0):
                return None

            def update(self, state, y, ref, ts, truth=None):
                return 1.0

        ek.register_controller(Shape)
        tiny = load_scenario("fast-light").with_overrides({"duration": 0.01, "eval_window": 0.005})
        ek.simulate(Shape(), tiny)


def test_a_file_plugin_and_an_installed_one_of_the_same_name_is_an_error(workspace, capsys):
    """The file's class (name "adrc") used to win silently over the installed adrc, while
    registering it after the entry points raised. One rule now: installed first, then an
    error naming both."""
    code, _, err = run_cli(capsys, "simulate", "-c", "clash.py:Bad", "-s", "fast-light")
    assert code == 2 and "name clash: 'adrc'" in err, err
    assert "installed plug-in 'adrc'" in err and "clash.py" in err


def test_dask_address_from_the_environment_is_checked(workspace, capsys, monkeypatch):
    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", "junk")
    before = tree_hash(workspace)
    code, _, err = run_cli(capsys, "montecarlo", "spec.toml", "--out", "new")
    assert code == 2 and "$DASK_SCHEDULER_ADDRESS" in err and "Traceback" not in err
    assert tree_hash(workspace) == before


def _command_paths() -> list[list[str]]:
    """Every leaf command of the ``ehakit`` CLI (``["rig", "serve"]`` included)."""
    import typer.main

    from ehakit.cli import app

    paths = []

    def walk(group, path):
        for name, cmd in sorted(group.commands.items()):
            (walk(cmd, [*path, name]) if getattr(cmd, "commands", None) else
             paths.append([*path, name]))  # fmt: skip

    walk(typer.main.get_command(app), [])
    return paths


def _declared_help(path: list[str]) -> list[str]:
    import typer.main

    from ehakit.cli import app

    cmd = typer.main.get_command(app)
    for name in path:
        cmd = cmd.commands[name]
    return [cmd.help or ""] + [getattr(p, "help", None) or "" for p in cmd.params]


@pytest.mark.parametrize("path", _command_paths(), ids=" ".join)
def test_every_commands_help_shows_each_declared_unit(path, capsys):
    """Rich markup read "[s]", "[kg]", "[deg]", "[ms]", "[rad/s²]" as style tags and deleted
    them ("Length .") in excite, run, rig serve and identify; every flag showed <bool>."""
    code, out, _ = run_cli(capsys, *path, "--help")
    assert code == 0
    shown = " ".join(out.split())
    units = {u for text in _declared_help(path) for u in re.findall(r"\[[^\[\]]+\]", text)}
    assert [u for u in sorted(units) if " ".join(u.split()) not in shown] == []
    assert "<bool>" not in out


def test_version_and_exit_codes_in_help(capsys):
    code, out, _ = run_cli(capsys, "--version")
    assert code == 0 and out.strip() == f"ehakit {ek.__version__}"
    code, out, _ = run_cli(capsys, "--help")
    assert code == 0 and "130" in out and "interrupted" in out


def test_file_errors_name_the_file(workspace, capsys):
    for name, needle in [
        ("junk.toml", "not UTF-8"),
        ("dir.toml", "is a directory"),
        ("nosuch.toml", "no such file"),
        ("empty.toml", "is empty"),
    ]:
        _, _, err = run_cli(capsys, *SIM, "--rig", name)
        assert name in err and needle in err, err


# --- the output-folder rule -----------------------------------------------------------------


def test_force_replaces_only_what_ehakit_wrote(tmp_path):
    out = tmp_path / "o"
    with output_folder(out, "demo", planned=("a.txt", "figs")):
        write_text(out / "a.txt", "1")
        write_text(out / "figs" / "x.png", "png")
    (out / "notes.txt").write_text("mine")
    (out / "mine").mkdir()
    (out / "mine" / "k.txt").write_text("k")
    with pytest.raises(OutputFolderError, match="not empty"):
        check_output(out, "demo", planned=("a.txt", "figs"))
    with output_folder(out, "demo", force=True, planned=("a.txt", "figs")):
        write_text(out / "a.txt", "2")
    assert (out / "a.txt").read_text() == "2" and not (out / "figs" / "x.png").exists()
    assert (out / "notes.txt").read_text() == "mine" and (out / "mine" / "k.txt").exists()
    # A user's file inside a folder ehakit writes is named and kept, even with --force.
    (out / "figs").mkdir()
    (out / "figs" / "my-sketch.png").write_bytes(b"sketch")
    with pytest.raises(OutputFolderError, match=r"my-sketch\.png was not written by ehakit"):
        check_output(out, "demo", force=True, planned=("a.txt", "figs"))
    assert (out / "figs" / "my-sketch.png").read_bytes() == b"sketch"
    manifest = json.loads((out / MANIFEST).read_text())
    assert list(manifest["files"]) == ["a.txt"] and manifest["complete"] is True


def test_a_file_ehakit_did_not_write_is_never_replaced(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    (out / "report.md").write_text("the user's report")
    with pytest.raises(OutputFolderError, match="was not written by ehakit"):
        check_output(out, "demo", force=True, planned=("report.md",))
    assert (out / "report.md").read_text() == "the user's report"


def test_an_interrupted_run_is_replaced_without_force(tmp_path):
    out = tmp_path / "o"
    with pytest.raises(KeyboardInterrupt), output_folder(out, "demo", planned=("r.json",)):
        write_text(out / "r.json", "half")
        raise KeyboardInterrupt
    assert json.loads((out / MANIFEST).read_text())["complete"] is False
    with output_folder(out, "demo", planned=("r.json",)):  # no --force needed
        write_text(out / "r.json", "whole")
    assert (out / "r.json").read_text() == "whole"
    with pytest.raises(OutputFolderError, match="not empty"):  # a finished run needs --force
        check_output(out, "demo", planned=("r.json",))


def test_out_that_cannot_be_created(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputFolderError, match="is a file"):
        check_output(tmp_path / "f" / "deeper" / "out", "demo")
    with pytest.raises(OutputFolderError, match="not a folder"):
        check_output(tmp_path / "f", "demo")


def test_montecarlo_force_keeps_the_users_notes_and_subfolder(workspace, capsys):
    code, _, err = run_cli(capsys, "montecarlo", "spec.toml", "--out", "mc", "--no-figures")
    assert code == 0, err
    mc = workspace / "mc"
    (mc / "notes.txt").write_text("keep me")
    (mc / "mine").mkdir()
    (mc / "mine" / "plot.py").write_text("print(1)")
    code, _, err = run_cli(capsys, "montecarlo", "spec.toml", "--out", "mc", "--no-figures")
    assert code == 2 and "--force" in err
    code, _, err = run_cli(
        capsys, "montecarlo", "spec.toml", "--out", "mc", "--force", "--no-figures"
    )
    assert code == 0, err
    assert (mc / "notes.txt").read_text() == "keep me"
    assert (mc / "mine" / "plot.py").read_text() == "print(1)"
    assert (mc / "summary.json").is_file()


def test_an_interrupted_reproduce_never_deletes_or_overwrites_the_users_files(
    workspace, capsys, monkeypatch
):
    """The issue's case: `reproduce --out rp7` stopped after writing its logs; the user
    then writes report.html, logs/my.txt and figures/a.png; the next reproduce (without
    and with --force) overwrote report.html and deleted the other two (exit 0)."""
    from ehakit.comparison import report

    real = report.write_figures

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(report, "write_figures", interrupted)
    args = ["reproduce", "--out", "rp7", "--controllers", "pid"]
    code, _, err = run_cli(capsys, *args)
    assert code == 130, err
    rp7 = workspace / "rp7"
    assert sorted(p.name for p in (rp7 / "logs").iterdir())  # the run wrote its logs
    monkeypatch.setattr(report, "write_figures", real)
    (rp7 / "report.html").write_text("x")
    (rp7 / "logs" / "my.txt").write_text("x")
    (rp7 / "figures").mkdir()
    (rp7 / "figures" / "a.png").write_text("x")
    before = tree_hash(workspace)
    for extra in ([], ["--force"]):
        code, out, err = run_cli(capsys, *args, *extra)
        assert code == 2 and "was not written by ehakit" in err, err
        assert len([ln for ln in err.splitlines() if ln.startswith("error:")]) == 1
        assert "Traceback" not in out + err and err.startswith("error:")  # no progress line
        assert tree_hash(workspace) == before
    # Moved away, the next run replaces only its own files (its logs) without --force.
    for rel in ("report.html", "logs/my.txt", "figures/a.png"):
        (rp7 / rel).rename(workspace / rel.replace("/", "_"))
    (rp7 / "notes.txt").write_text("mine")
    code, _, err = run_cli(capsys, *args)
    assert code == 0, err
    assert (rp7 / "notes.txt").read_text() == "mine"
    assert json.loads((rp7 / MANIFEST).read_text())["complete"] is True


def ctrl_c_at_the_second_chunk(monkeypatch):
    """Make a study's second chunk write raise KeyboardInterrupt (Ctrl-C); returns the
    function that puts the real writer back."""
    from ehakit.study import store

    real = store.StudyFolder.write_chunk
    calls = {"n": 0}

    def interrupted(self, chunk, table):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(self, chunk, table)

    monkeypatch.setattr(store.StudyFolder, "write_chunk", interrupted)
    return lambda: monkeypatch.setattr(store.StudyFolder, "write_chunk", real)


def test_an_interrupted_montecarlo_keeps_its_chunks_and_the_users_files(
    workspace, capsys, monkeypatch
):
    """The issue's case: interrupt a study, add figures/mine.png, chunks/mine.txt and a
    summary.csv of one's own, then run another spec into the folder (no --resume, no
    --force): all three and the finished chunks were deleted, exit 0."""
    restore = ctrl_c_at_the_second_chunk(monkeypatch)
    code, _, err = run_cli(capsys, "montecarlo", "spec.toml", "--out", "mci", "--no-figures")
    assert code == 130, err
    restore()
    mci = workspace / "mci"
    assert [p.name for p in (mci / "chunks").glob("chunk-*.parquet")] == ["chunk-000000.parquet"]
    (workspace / "other.toml").write_text(SPEC.replace("seed = 1", "seed = 2"))
    (mci / "figures").mkdir()
    (mci / "figures" / "mine.png").write_text("x")
    (mci / "chunks" / "mine.txt").write_text("x")
    (mci / "summary.csv").write_text("my,own\n")
    before = tree_hash(workspace)
    code, _, err = run_cli(capsys, "montecarlo", "other.toml", "--out", "mci")
    assert code == 2 and "interrupted" in err and "--resume" in err and "--force" in err, err
    assert tree_hash(workspace) == before
    for extra in (["--force"], ["--resume"]):  # --resume: a different study, or user files
        code, _, err = run_cli(capsys, "montecarlo", "other.toml", "--out", "mci", *extra)
        assert code == 2, err
        assert tree_hash(workspace) == before
    code, _, err = run_cli(capsys, "montecarlo", "spec.toml", "--out", "mci", "--resume")
    assert code == 2 and "not written by ehakit" in err, err  # its summary.csv is the user's
    assert tree_hash(workspace) == before
    # Moved away (a file inside a folder ehakit writes is in its way too), the study
    # resumes with its finished chunk.
    for rel in ("summary.csv", "figures/mine.png", "chunks/mine.txt"):
        (mci / rel).rename(workspace / rel.replace("/", "_"))
    code, out, err = run_cli(
        capsys, "montecarlo", "spec.toml", "--out", "mci", "--resume", "--no-figures"
    )
    assert code == 0 and "already done 1" in out, err


def test_ctrl_c_during_montecarlo_says_how_to_resume(workspace, capsys, monkeypatch):
    restore = ctrl_c_at_the_second_chunk(monkeypatch)
    code, _, err = run_cli(
        capsys, "montecarlo", "spec.toml", "--out", "my mc", "--no-figures", "--force"
    )
    assert code == 130 and "Traceback" not in err
    # The printed command is the user's own (options kept, --force dropped, a path with a
    # space quoted) and it works as printed.
    hint = err.strip().splitlines()[-1].split("continue with: ")[1]
    assert hint == "ehakit montecarlo spec.toml --out 'my mc' --no-figures --resume"
    restore()
    code, out, err = run_cli(capsys, *shlex.split(hint)[1:])
    assert code == 0, err
    assert "already done 1" in out


def test_the_resume_command_keeps_the_users_options():
    from ehakit import cli_common

    cli_common.record_command_line(
        ["tune", "-c", "all", "--variations", "1", "--out", "a b", "--force"]
    )
    try:
        assert cli_common.resume_command("x", replace={"-c": "pid"}) == (
            "ehakit tune -c pid --variations 1 --out 'a b' --resume"
        )
        cli_common.record_command_line(["calibrate", "--resume", "--controller=all"])
        assert cli_common.resume_command("x", replace={"--controller": "stw"}) == (
            "ehakit calibrate --resume --controller=stw"
        )
    finally:
        cli_common._ARGV = None
    assert cli_common.resume_command("fallback") == "fallback"


# --- pre-run checks ---------------------------------------------------------------------------


def test_memory_guard_refuses_before_allocating():
    rig = load_rig("table1-low-leak")  # 19.x GiB measured there (noise-free: no noise array)
    scen = load_scenario("slow-light").with_overrides({"duration": 100000.0})
    tracemalloc.start()
    with pytest.raises(PreflightError, match=r"19\.\d GiB"):
        ek.simulate(ek.make_controller("pid"), scen, rig)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 50 * 2**20  # refused with the number, nothing of the 19 GiB allocated
    assert run_bytes(10_000, 23, True) < MEMORY_LIMIT < run_bytes(10**8, 23, False)


def test_rk4_bound_refuses_a_stiff_plant_and_the_refused_answer_is_wrong():
    from ehakit.result import RunResult
    from ehakit.sim.run import execute, prepare

    stiff = load_rig("air-friction-rig").with_overrides({"plant.beta": 1e10})
    scen = load_scenario("fast-light")
    with pytest.raises(PreflightError, match=r"timing\.substeps >= 2"):
        ek.simulate(
            ek.make_controller("esmobc"), scen, stiff.with_overrides({"timing.substeps": 1})
        )
    assert rk4_bound(stiff, scen).min_substeps == 2
    # A run that opens a relief valve is checked there, on its log: a valve part-way open
    # is the plant's stiffest mode. At beta = 1e10 ESMOBC's saturated command reaches it
    # and 10 substeps are unstable there (Me was 0.51 deg against 0.19-0.25 at 20-80).
    # Measured on table1-low-leak, the default rig until issue 19.
    stiff_default = load_rig("table1-low-leak").with_overrides({"plant.beta": 1e10})
    with pytest.raises(PreflightError, match=r"relief valve.*timing\.substeps >= (\d+)") as info:
        ek.simulate(ek.make_controller("esmobc"), "slow-light", stiff_default)
    need = int(re.search(r"substeps >= (\d+)", str(info.value)).group(1))
    assert 10 < need <= 100
    ek.simulate(  # enough substeps: runs
        ek.make_controller("esmobc"),
        load_scenario("slow-light").with_overrides({"duration": 2.0, "eval_window": 1.0}),
        stiff_default.with_overrides({"timing.substeps": need}),
    )
    for preset in ("default-rig", "table1-low-leak"):  # the presets pass
        assert rk4_bound(load_rig(preset), scen).min_substeps <= 10

    # What the refusal prevents: the unchecked engine at 1 substep gives an answer 25x off
    # (ESMOBC, table1-low-leak); at the bound it is within 10 % of the fine step (measured:
    # the bound is necessary, not sufficient, docs/reliability.md).
    rig = load_rig("table1-low-leak")
    short = scen.with_overrides({"duration": 12.0, "eval_window": 5.0})
    ctrl = ek.make_controller("esmobc")
    with pytest.raises(PreflightError):
        check_run(ctrl, short, rig.with_overrides({"timing.substeps": 1}))

    def me(sub):
        r = rig.with_overrides({"timing.substeps": sub})
        inp = prepare(ctrl, short, r)
        res = RunResult(
            log=execute(inp),
            controller=ctrl,
            scenario=short,
            rig=r,
            seed=0,
            eval_start=inp.eval_start,
            u_limit=inp.u_limit,
        )
        return res.metrics()["Me_deg"]

    fine = me(10)
    assert me(1) > 10 * fine
    assert me(rk4_bound(rig, short).min_substeps) == pytest.approx(fine, rel=0.15)


def test_nyquist_refused_and_observer_warned(capsys):
    rig = load_rig("default-rig")
    scen = load_scenario("fast-light")
    with pytest.raises(PreflightError, match="Nyquist"):
        check_run(
            ek.make_controller("pid"), scen.with_overrides({"reference.frequency_hz": 500}), rig
        )
    assert check_run(ek.make_controller("esmobc"), scen, rig) == []  # the defaults are fine
    slow = ek.make_controller("esmobc").with_overrides({"observer.eta": 0.5})  # L = 62.5 < 135
    assert any("Hurwitz" in w for w in check_observer(slow, rig))
    euler = ek.make_controller("esmobc").with_overrides(
        {"observer.substeps": 1, "observer.eta": 40.0}
    )
    assert any("forward-Euler" in w for w in check_observer(euler, rig))
    code, out, err = run_cli(
        capsys,
        "simulate",
        "-c",
        "esmobc",
        "-s",
        "fast-light",
        "--json",
        "--set",
        "controller.observer.eta=0.5",
        "--set",
        "scenario.duration=6",
        "--set",
        "scenario.eval_window=2",
    )
    assert code == 0, err
    assert "warning: observer eta/eps" in err
    assert any("Hurwitz" in w for w in json.loads(out)["warnings"])


def test_an_unstable_observer_update_is_warned_before_the_run_for_a_monitor_too():
    """PID at Ts = 3.5 ms ended with NaN at 6.2 s (exit 1) and no word before: its ESMO
    monitor's one Euler step a sample is unstable above 1.49 ms (L = 250 1/s). Measured on
    table1-low-leak (on paper-evidence's stiffer chambers the plant's RK4 at 10 substeps is
    refused first at this period)."""
    rig = load_rig("table1-low-leak").with_overrides({"timing.sample_time": 3.5e-3})
    warns = check_run(ek.make_controller("pid"), load_scenario("fast-light"), rig)
    assert any("forward-Euler" in w and "substeps >= 3" in w and "monitor" in w for w in warns)
    esmo = ek.make_controller("pid").observer
    assert esmo.euler_stable(1.4e-3) and not esmo.euler_stable(1.6e-3)
    assert esmo.stable_substeps(3.5e-3) == 3 and esmo.euler_stable(3.5e-3, 3)
    assert check_run(ek.make_controller("pid"), load_scenario("fast-light"), load_rig()) == []


def test_a_command_pinned_at_the_pump_limit_is_warned(capsys):
    code, out, err = run_cli(
        capsys,
        *SIM,
        "--json",
        "--set",
        "plant.pump_speed_max=5",
        "--set",
        "scenario.duration=6",
        "--set",
        "scenario.eval_window=2",
    )
    assert code == 0, err
    doc = json.loads(out)
    assert doc["metrics"]["sat_frac"] >= 0.95
    assert any("pump limit" in w for w in doc["warnings"]) and "warning:" in err


def test_a_command_at_the_limit_and_estimates_that_explain_nothing_are_warned(capsys):
    """ESMOBC on ``table1-low-leak`` (the default rig of issue 15; on the default rig of
    the second calibration round it is never at the limit): at the pump limit ~37 % of the
    window (more than 5 %), and its disturbance estimate misses its target by more than
    half its rms. simulate --json shows the same warnings check_result gives reproduce."""
    from ehakit.sim.preflight import check_result, run_estimate_ratios

    short = ["--set", "scenario.duration=4", "--set", "scenario.eval_window=2"]
    code, out, err = run_cli(capsys, "simulate", "-c", "esmobc", "-s", "fast-light", "--json",
                             "--rig", "table1-low-leak", *short)  # fmt: skip
    assert code == 0, err
    doc = json.loads(out)
    assert 0.05 < doc["metrics"]["sat_frac"] < 0.95
    limit = [w for w in doc["warnings"] if "pump limit" in w]
    assert len(limit) == 1 and f"{100 * doc['metrics']['sat_frac']:.0f} %" in limit[0]
    missed = [w for w in doc["warnings"] if "estimate" in w]
    assert any("xhe" in w for w in missed) and not any("xh2" in w for w in missed)
    assert err.count("warning:") == len(doc["warnings"])
    scen = load_scenario("fast-light").with_overrides({"duration": 4.0, "eval_window": 2.0})
    result = ek.simulate(ek.make_controller("esmobc"), scen, "table1-low-leak")
    assert check_result(result) == doc["warnings"]
    ratios = run_estimate_ratios(result)
    assert ratios["xhe"] > 0.5 > ratios["xh2"]
    # The matched rig (truth = ESMOBC's model): never at the limit, estimates follow: quiet.
    matched = ek.simulate(ek.make_controller("esmobc"), scen, "table1")
    assert matched.metrics()["sat_frac"] == 0
    assert max(run_estimate_ratios(matched).values()) < 0.5
    assert check_result(matched) == []
    # A baseline has no ESMO to judge.
    assert run_estimate_ratios(ek.simulate(ek.make_controller("pid"), scen)) == {}


def test_the_limit_warning_starts_above_five_percent():
    from ehakit.sim.preflight import estimate_warnings, limit_warning

    assert limit_warning(0.05, 2000.0) == [] and limit_warning(None, 2000.0) == []
    assert "6 %" in limit_warning(0.06, 2000.0)[0]
    assert "not the controller" in limit_warning(0.97, 2000.0)[0]
    assert estimate_warnings({"xh2": 0.5, "xh3": 0.2}) == []
    (only,) = estimate_warnings({"xh2": 0.1, "xhe": 1.0})
    assert "xhe" in only and "1.00 x" in only


# --- margins: ehakit's against python-control's, decided by closed-loop eigenvalues ----------


def test_margins_agree_with_python_control_and_the_perturbed_closed_loop():
    control = pytest.importorskip("control")
    from ehakit.analysis.linearize import (
        default_frequencies,
        loop_frequency_response,
        margins,
        perturbed_radius,
    )
    from ehakit.analysis.operating import sliding_point

    point = sliding_point(ek.make_controller("pid"), load_rig("default-rig"), 0.6, 1.0, 1.0)
    lin = point.linearize()
    m = margins(lin)
    w = default_frequencies(lin.ts)
    # The frequency response equals the exported state space's...
    L = lin.loop_ss()
    zs = np.exp(1j * w[::400] * lin.ts)
    direct = np.array([complex(np.squeeze(L(z))) for z in zs])
    assert np.allclose(loop_frequency_response(lin, w[::400]), direct, rtol=1e-9)
    # ... and python-control on it gives ehakit's margins.
    gm, pm, sm, *_ = control.stability_margins(
        control.frd(loop_frequency_response(lin, w), w, dt=lin.ts)
    )
    assert (gm, pm, sm) == pytest.approx((m.gain_margin, m.phase_margin, m.stability_margin))
    assert len(m.phase_crossings) >= 1 and len(m.gain_crossings) >= 1
    # The closed-loop eigenvalues decide: stable just inside both margins, unstable outside.
    gm = m.gain_margin
    assert perturbed_radius(lin, 0.99 * gm) < 1 < perturbed_radius(lin, 1.01 * gm)
    lag = math.radians(m.phase_margin)
    assert perturbed_radius(lin, np.exp(-1j * 0.97 * lag)) < 1
    assert perturbed_radius(lin, np.exp(-1j * 1.03 * lag)) > 1
    # python-control on the state space itself is wrong here (integrators at z = 1 and a
    # near pole-zero cancellation): its gain margin < 1 is refuted by the eigenvalues.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "falling back to 'frd'" in some versions
        gm_ss = control.stability_margins(L)[0]
    if gm_ss < 1:
        assert perturbed_radius(lin, gm_ss) < 1


@pytest.mark.slow
def test_ctrl_c_during_reproduce_leaves_a_folder_the_next_run_replaces(
    workspace, capsys, monkeypatch
):
    from ehakit.comparison import report

    real = report.write_figures

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(report, "write_figures", interrupted)
    code, _, err = run_cli(capsys, "reproduce", "--out", "res", "--ensemble", "none")
    assert code == 130 and "replaces it without --force" in err
    assert json.loads((workspace / "res" / MANIFEST).read_text())["complete"] is False
    monkeypatch.setattr(report, "write_figures", real)
    code, _, err = run_cli(capsys, "reproduce", "--out", "res", "--ensemble", "none")  # no --force
    assert code == 0, err
    assert json.loads((workspace / "res" / MANIFEST).read_text())["complete"] is True
    warned = json.loads((workspace / "res" / "results.json").read_text())["warnings"]
    assert warned and all("esmobc" in w for w in warned)  # ESMOBC at the pump limit


def test_analyze_on_a_controller_that_reads_the_truth_is_a_note_not_a_crash():
    """ORACLE's memory (11 slots) is longer than ESMOBC's steady_memory (3): the sliding
    point ran its compiled step on too short an array and ehakit died with a heap error
    (free(): invalid size, exit 134/139). Non-linearisable controllers are now skipped with
    their reason before any compiled step runs, and a wrong-length memory is refused."""
    from ehakit.analysis import analyze
    from ehakit.analysis.operating import sliding_point

    rig = load_rig("default-rig")
    oracle = ek.make_controller("oracle")
    with pytest.raises(ValueError, match="cannot be linearised"):
        sliding_point(oracle, rig, 0.6, 1.0, 1.0)
    report = analyze(oracle, rig, [load_scenario("fast-light")], n_points=1, sweep=False,
                     scan=False)  # fmt: skip
    assert report.points == [] and any("ORACLE" in n for n in report.notes)
