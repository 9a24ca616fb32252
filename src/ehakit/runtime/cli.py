"""``ehakit rig serve`` (the virtual rig) and ``ehakit run`` (the real-time runtime).

Register in ``ehakit/cli.py`` with::

    from ehakit.runtime.cli import rig_app, run_command

    app.add_typer(rig_app, name="rig")
    app.command("run")(run_command)

Exit status of ``run``: 0 completed, 1 faulted, 130 interrupted (Ctrl-C, SIGTERM),
2 bad input, 3 internal error. ``DIR/run.json`` is written on every exit path once the
run has started.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import sys
from pathlib import Path
from typing import Annotated

import typer

from ehakit.cli_common import RigOption, typer_app

EXIT_FAULTED = 1
EXIT_INTERRUPTED = 130

RtOption = Annotated[
    int,
    typer.Option(
        "--rt-priority",
        help="SCHED_FIFO priority 1..99 (Linux; needs CAP_SYS_NICE, else a warning); 0: off.",
    ),
]


@contextlib.contextmanager
def _realtime(priority: int):
    from ehakit.runtime.pacing import realtime

    with realtime(priority) as warning:
        if warning:
            print(f"warning: {warning}", file=sys.stderr)
        yield


rig_app = typer_app(
    help="The virtual rig: the truth plant on the wall clock behind the UDP frame protocol."
)


@contextlib.contextmanager
def _stop_on_signals():
    """Turn SIGINT/SIGTERM into a flag the loops poll; restore the handlers after."""
    flag = {"stop": False, "signal": None}

    def handler(signum, _frame):
        flag["stop"], flag["signal"] = True, signum

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield flag
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _parse_pair(text: str | None, option: str, cast=float) -> tuple | None:
    if text is None:
        return None
    a, sep, b = text.partition(":")
    try:
        if not sep:
            raise ValueError
        return float(a), cast(b)
    except ValueError:
        raise ValueError(f"{option} {text!r}: expected A:B, e.g. {option} 1.0:20") from None


# ---------------------------------------------------------------------------------------
# ehakit rig serve
# ---------------------------------------------------------------------------------------


@rig_app.command("serve")
def serve_command(
    rig: RigOption = None,
    load_mass: Annotated[
        float | None, typer.Option("--load-mass", metavar="KG", help="Hanging load [kg].")
    ] = None,
    start_angle: Annotated[
        float, typer.Option("--start-angle", metavar="DEG", help="Angle at rest at start [deg].")
    ] = 5.0,
    host: Annotated[
        str, typer.Option(help="Address to bind; anything but loopback exposes the rig.")
    ] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="UDP port (0: any free one; printed).")] = 5005,
    pressure: Annotated[
        bool, typer.Option("--pressure", help="Report chamber pressures (a rig with sensors).")
    ] = False,
    hold_ms: Annotated[
        float, typer.Option("--hold-ms", help="Stop the pump after this long without a command.")
    ] = 50.0,
    drop: Annotated[float, typer.Option(help="Probability of losing each reply.")] = 0.0,
    drop_burst: Annotated[
        str | None,
        typer.Option(metavar="S:N", help="Lose N replies in a row from S seconds on."),
    ] = None,
    delay: Annotated[float, typer.Option(metavar="MS", help="Send every reply late [ms].")] = 0.0,
    corrupt: Annotated[
        float, typer.Option(help="Probability of flipping one bit of each reply.")
    ] = 0.0,
    freeze_encoder_at: Annotated[
        float | None, typer.Option(metavar="S", help="Freeze the encoder from S seconds on.")
    ] = None,
    encoder_jump_at: Annotated[
        float | None,
        typer.Option(metavar="S", help="The encoder reads 10 deg more from S seconds on."),
    ] = None,
    stall_at: Annotated[
        float | None,
        typer.Option(metavar="S", help="From S seconds on each reply takes --stall-ms."),
    ] = None,
    stall_ms: Annotated[
        float | None, typer.Option(help="Reply time while stalled [ms] (default 1.5 samples).")
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the random fault injection.")] = 0,
    rt_priority: RtOption = 50,
) -> None:
    """Serve the truth plant over UDP until SIGINT/SIGTERM (docs/protocol.md).

    Fault times (S) count from the first valid command of each `ehakit run`.

    Example: ehakit rig serve --port 0 --drop 0.01
    """
    from ehakit.cli_common import error_exit

    with error_exit():
        _serve(
            rig, load_mass, start_angle, host, port, pressure, hold_ms, drop, drop_burst,
            delay, corrupt, freeze_encoder_at, encoder_jump_at, stall_at, stall_ms, seed,
            rt_priority,
        )  # fmt: skip


def _serve(
    rig_name, load_mass, start_angle, host, port, pressure, hold_ms, drop, drop_burst, delay,
    corrupt, freeze_encoder_at, encoder_jump_at, stall_at, stall_ms, seed, rt_priority,
) -> None:  # fmt: skip
    from ehakit.params.presets import DEFAULT_RIG, load_rig
    from ehakit.runtime.virtual_rig import FaultPlan, UdpRigServer, VirtualRig

    if not 0 <= port < 65536:
        raise ValueError(f"--port {port}: allowed 0..65535")
    if load_mass is not None and not 0 <= load_mass <= 1e3:
        raise ValueError(f"--load-mass {load_mass:g} kg: allowed 0 .. 1000 kg")
    burst = _parse_pair(drop_burst, "--drop-burst", int)
    plan = FaultPlan(
        drop=drop,
        drop_burst=burst,
        delay=delay * 1e-3,
        corrupt=corrupt,
        freeze_encoder_at=freeze_encoder_at,
        encoder_jump_at=encoder_jump_at,
        stall_at=stall_at,
        stall=None if stall_ms is None else stall_ms * 1e-3,
        seed=seed,
    )
    if not 0 <= rt_priority <= 99:
        raise ValueError(f"--rt-priority {rt_priority}: allowed 0 (off) or 1..99")
    the_rig = load_rig(rig_name or DEFAULT_RIG)
    vrig = VirtualRig(
        the_rig,
        load_mass=load_mass,
        start_angle=math.radians(start_angle),
        faults=plan,
        pressure=pressure,
        hold_timeout=hold_ms * 1e-3,
    )
    try:
        server = UdpRigServer(vrig, host, port)
    except OSError as exc:
        raise ValueError(f"cannot bind udp://{host}:{port}: {exc.strerror or exc}") from None
    if not host.startswith("127."):
        print(f"warning: bound to {host}, not loopback: anyone on that network can drive it")
    vrig.advance(vrig.clock())  # warm the compiled step before the first command
    with _realtime(rt_priority), _stop_on_signals() as flag:
        # Announced once a signal stops it cleanly: a supervisor may signal right after.
        print(f"listening on udp://{server.address[0]}:{server.port} ({the_rig.name})",
              flush=True)  # fmt: skip
        try:
            server.serve(lambda: flag["stop"])
        finally:
            server.close()
    print("stopped: " + json.dumps(vrig.summary()), flush=True)
    sys.stderr.flush()
    # Everything is closed and printed; skip the interpreter's final garbage collection of
    # the compiled code (seconds), so a supervisor's SIGTERM sees a prompt exit. Stopped by
    # a signal (Ctrl-C, SIGTERM) is "interrupted", as for every command: 130.
    os._exit(EXIT_INTERRUPTED)


# ---------------------------------------------------------------------------------------
# ehakit run
# ---------------------------------------------------------------------------------------

#: What ``ehakit run`` writes in OUT (the output-folder rule's ``planned``, ehakit.outdir). A
#: run's log is data in itself: an interrupted or faulted run is never replaced without
#: --force.
RUN_OUTPUTS = ("run.json", "log.parquet")


def out_folder(out: Path, force: bool, check_only: bool = False):
    """The output-folder rule (:mod:`ehakit.outdir`) for ``ehakit run``: ``check_only``
    checks now (before anything runs); otherwise the context manager to write inside."""
    from ehakit.outdir import check_output, output_folder

    opts = dict(force=force, planned=RUN_OUTPUTS, replace_interrupted=False)
    if check_only:
        return check_output(out, "run", **opts)
    return output_folder(out, "run", **opts)


def write_run_json(path: Path, document: dict) -> None:
    """Write ``run.json`` atomically (temporary file, then rename); NaN becomes null."""

    def clean(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, list):
            return [clean(x) for x in v]
        return v

    from ehakit.outdir import write_text

    write_text(path, json.dumps(clean(document), indent=2) + "\n")


def run_command(
    controller: Annotated[
        str, typer.Option("--controller", "-c", help="esmobc, pid, pidvff or stw.")
    ],
    scenario: Annotated[
        str, typer.Option("--scenario", "-s", help="Scenario name or TOML (the reference).")
    ],
    hardware: Annotated[
        str, typer.Option("--hardware", metavar="udp://HOST:PORT", help="The rig's address.")
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output directory (log, run.json).")],
    duration: Annotated[
        float | None,
        typer.Option(metavar="S", help="Armed run length [s] (default: the scenario's)."),
    ] = None,
    dashboard: Annotated[
        bool, typer.Option("--dashboard", help="Serve the live page; the page arms the rig.")
    ] = False,
    dashboard_port: Annotated[
        int, typer.Option(help="Port of the page on 127.0.0.1 (0: any free one).")
    ] = 8765,
    rig: RigOption = None,
    settings: Annotated[
        list[str] | None,
        typer.Option(
            "--set", metavar="KEY=VALUE", help="controller.NAME=VALUE or scenario.NAME=VALUE."
        ),
    ] = None,
    link_timeout_ms: Annotated[
        float, typer.Option("--link-timeout-ms", help="Fault after this long without a reading.")
    ] = 20.0,
    max_overruns: Annotated[
        int, typer.Option(help="Fault after this many consecutive overrun ticks.")
    ] = 5,
    slew: Annotated[
        float, typer.Option(help="Command slew limit [rad/s²] (per tick: slew·Ts).")
    ] = 1e6,
    angle_limits: Annotated[
        str | None,
        typer.Option(
            metavar="LO:HI", help="Soft angle limits [deg] (default: 10 % inside the range)."
        ),
    ] = None,
    angle_margin: Annotated[
        float, typer.Option(help="Only inward commands this close to a limit [deg].")
    ] = 5.0,
    pressure_limit: Annotated[
        float | None,
        typer.Option(
            metavar="MPA", help="Chamber pressure limit [MPa abs] if the rig measures pressure."
        ),
    ] = None,
    force: Annotated[
        bool, typer.Option("--force", help="Replace the files a previous run wrote in OUT.")
    ] = False,
    rt_priority: RtOption = 50,
) -> None:
    """Run a controller on a rig in real time, with the safety supervisor and a crash-safe log.

    Soft real time: the loop keeps absolute 1 kHz deadlines on a general-purpose OS and
    counts the ones it misses. Writes OUT/log.parquet (chunked) and OUT/run.json.

    Example: ehakit run -c esmobc -s fast-light --hardware udp://127.0.0.1:5005 --out run1

    Exit status: 0 completed, 1 faulted, 130 interrupted, 2 bad input.
    """
    from ehakit.cli_common import error_exit

    with error_exit():
        _run(
            controller, scenario, hardware, out, duration, dashboard, dashboard_port, rig,
            settings, link_timeout_ms, max_overruns, slew, angle_limits, angle_margin,
            pressure_limit, force, rt_priority,
        )  # fmt: skip


def _run(
    controller, scenario, hardware_url, out, duration, dashboard, dashboard_port, rig_name,
    items, link_timeout_ms, max_overruns, slew, angle_limits, angle_margin, pressure_limit,
    force, rt_priority,
) -> None:  # fmt: skip
    from ehakit.cli_common import CliError
    from ehakit.control import make_controller
    from ehakit.overrides import apply_settings, parse_settings
    from ehakit.params.presets import DEFAULT_RIG, load_rig
    from ehakit.runtime.hardware import UdpHardware, parse_udp_url
    from ehakit.runtime.runner import refuse_simulator_only
    from ehakit.runtime.supervisor import rig_limits
    from ehakit.scenario import load_scenario
    from ehakit.sim.run import resolve

    parsed = parse_settings(items)
    if parsed.rig:
        raise CliError("ehakit run takes controller.* and scenario.* settings only")
    the_rig, ctrl, scen = apply_settings(
        parsed, load_rig(rig_name or DEFAULT_RIG), make_controller(controller),
        load_scenario(scenario),
    )  # fmt: skip
    refuse_simulator_only(ctrl)
    parse_udp_url(hardware_url)
    ts = the_rig.timing.sample_time
    run_s = scen.duration if duration is None else duration
    if not ts <= run_s <= 1e6:
        raise CliError(f"--duration {run_s:g} s: allowed {ts:g} .. 1e6 s")
    eval_window = min(scen.eval_window, run_s)
    if angle_limits is not None:
        a, b = _parse_pair(angle_limits, "--angle-limits")
        angle_limits = (math.radians(a), math.radians(b))
    if not 0 < link_timeout_ms < math.inf or max_overruns < 1 or not slew > 0:
        raise CliError("--link-timeout-ms (finite), --max-overruns and --slew must be > 0")
    if not 0 < dashboard_port < 65536 and dashboard_port != 0:
        raise CliError(f"--dashboard-port {dashboard_port}: allowed 0..65535")
    if not 0 <= rt_priority <= 99:  # before OUT is created (pacing checks it too late)
        raise CliError(f"--rt-priority {rt_priority}: allowed 0 (off) or 1..99")
    if pressure_limit is not None and not 0 < pressure_limit < math.inf:
        raise CliError(f"--pressure-limit {pressure_limit:g} MPa: allowed > 0 and finite")
    ctrl = resolve(ctrl, the_rig)
    try:
        limits = rig_limits(
            the_rig,
            ctrl.u_limit,
            slew=slew,
            angle_limits=angle_limits,
            angle_margin=math.radians(angle_margin),
            pressure_limit=None if pressure_limit is None else pressure_limit * 1e6,
            link_timeout=link_timeout_ms * 1e-3,
            max_overruns=max_overruns,
        )
    except ValueError as exc:
        raise CliError(str(exc)) from None
    out_folder(out, force, check_only=True)  # before anything opens
    board = None
    with out_folder(out, force):
        hw = UdpHardware(hardware_url, ts)  # a socket only; closed below
        try:
            if dashboard:
                # Its own process, started before the loop takes real-time priority: the
                # page's server, websocket and JSON never share the loop's GIL or priority.
                from ehakit.runtime.dashboard import Dashboard

                board = Dashboard(port=dashboard_port)
                print(f"dashboard: {board.start()}", flush=True)
            # Before any thread starts, so the log writer inherits the priority: a thread at
            # normal priority would be preempted while holding the GIL the loop needs.
            with _realtime(rt_priority):
                _run_session(ctrl, scen, hw, out, ts, run_s, eval_window, limits, board)
        finally:
            hw.close()
            if board is not None:
                board.stop()


def _run_session(ctrl, scen, hw, out, ts, run_s, eval_window, limits, board) -> None:
    from ehakit.runtime.log import LOG_NAME, ChunkLog, ParquetChunks
    from ehakit.runtime.runner import (
        COMPLETED,
        FAULTED_RUN,
        INDEX_KEYS,
        INTERRUPTED,
        RunSettings,
        run,
    )  # fmt: skip

    settings = RunSettings(
        sample_time=ts,
        duration=run_s,
        eval_window=eval_window,
        limits=limits,
        auto_arm=board is None,
        end_on_fault=board is None,
    )
    sink = ParquetChunks(out / LOG_NAME)
    # The first reading tells whether the rig reports pressure; the log's columns follow.
    # Asked for until the connect timeout (a loaded rig may be late to answer); none by
    # then and the run faults on the link anyway.
    end = hw.clock() + settings.connect_timeout
    probe = None
    while probe is None and hw.clock() < end:
        probe = hw.read(min(end, hw.clock() + 0.05))
    log = ChunkLog(sink, chunk_rows=250, pressure=probe is not None and math.isfinite(probe.p1))
    document = {
        "state": INTERRUPTED,
        "faults": [],
        "missed_deadlines": 0,
        "lateness_ms": {"p50": None, "p99": None, "max": None},
        "metrics": dict.fromkeys(INDEX_KEYS),
        "metrics_window": {},
        "timing": {},
    }
    outcome = None
    try:
        print(
            f"running {ctrl.name} on {scen.name} against {hw.url} for {run_s:g} s "
            f"({'the page arms' if board else 'arms when the link is healthy'}); "
            f"log {out / LOG_NAME}",
            flush=True,
        )
        with _stop_on_signals() as flag:
            outcome = run(
                ctrl, hw, scen.reference, settings, log, operator=board, monitor=board,
                should_stop=lambda: flag["stop"],
            )  # fmt: skip
        document = outcome.to_json()
    except BaseException as exc:
        if not isinstance(exc, KeyboardInterrupt):
            document["state"] = FAULTED_RUN
            document["faults"].append(
                {"t": None, "kind": "internal_error", "detail": f"{type(exc).__name__}: {exc}"}
            )
        raise
    finally:
        try:
            log.flush()
            sink.close()
        finally:
            write_run_json(out / "run.json", document)
    _report(outcome, out)
    state = outcome.state
    if state == COMPLETED:
        return
    raise typer.Exit(EXIT_FAULTED if state == FAULTED_RUN else EXIT_INTERRUPTED)


def _report(outcome, out: Path) -> None:
    """The terminal summary: what the run did, its timing, its indexes, the link."""

    def fmt(d: dict) -> str:
        v = [d.get(k) for k in ("p50", "p99", "max")]
        return "-" if v[0] is None else "/".join(f"{x:.3g}" for x in v)

    tm = outcome.timing
    print(
        f"{outcome.state}: {outcome.ticks} ticks ({outcome.armed_ticks} armed), "
        f"missed deadlines {outcome.missed_deadlines} ({tm['late_wakes']} after a wake-up a "
        f"period or more late), late replies {tm['late_replies']}, missing replies "
        f"{tm['missing_replies']}"
    )
    print(
        f"timing ms p50/p99/max: wake-up late {fmt(tm['wake_ms'])} (before the spin), "
        f"tick start late {fmt(outcome.lateness_ms)}, deadline to command sent "
        f"{fmt(tm['send_ms'])}"
    )
    for f in outcome.faults:
        print(f"fault at t = {f.t:.3f} s: {f.kind}: {f.detail}", file=sys.stderr)
    m, w = outcome.metrics, outcome.window
    if m["Me_deg"] is not None:
        print(
            f"Me {m['Me_deg']:.3f} deg, mu {m['mu_deg']:.3f}, sigma {m['sigma_deg']:.3f}, "
            f"RMSE {m['rmse_deg']:.3f} (measured angle, last eval window: {w['used']} of "
            f"{w['grid_ticks']} ticks, {w['skipped']} skipped, {w['no_reading']} without a "
            "reading)"
        )
    elif outcome.state == "completed":
        print(
            f"no indexes: only {w['used']} of the last {w['grid_ticks']} ticks have a reading "
            f"({w['skipped']} skipped, {w['no_reading']} without a reading)"
        )
    link = {k: v for k, v in outcome.link.items() if v}
    print(f"link: {json.dumps(link)}")
    print(f"wrote {out / 'run.json'} and {out / 'log.parquet'}/")
