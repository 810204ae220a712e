"""``bendlab sim`` (serve the simulated devices), ``bendlab bend`` (run one bend test) and ``bendlab rig
check`` (the bring-up checklist)."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from bendlab.commands.common import EXIT_BAD_INPUT, EXIT_DEVICE, EXIT_FAILED, fail, print_json

DEFAULT_RIG = Path("configs/rig-sim.toml")


def _quiet_pymodbus() -> None:
    """pymodbus logs every retried timeout at ERROR with frame dumps; our links count and report them."""
    import logging

    if logging.getLogger().getEffectiveLevel() > logging.DEBUG:
        logging.getLogger("pymodbus").setLevel(logging.CRITICAL)


def _load(rig: Path, overrides):
    from confkit import ConfigError

    _quiet_pymodbus()
    from rig.config import load_rig_config

    try:
        return load_rig_config(rig, overrides or ())
    except ConfigError as exc:
        fail(str(exc), EXIT_BAD_INPUT)


class _ConsoleOperator:
    """The technician at the bench, asked on stderr (stdout stays the report)."""

    def press_platform(self, timeout_s: float) -> None:
        typer.echo(f"polarity: press the platform lightly with a finger, then let go (within {timeout_s:g} s)",
                   err=True)

    def stiff_specimen(self):
        import mechanics
        from rig.check import STIFF_SPECIMEN_MM

        typer.echo("ceiling: clamp a stiff bar (or a short solid rod) in the vise over the platform; the vise will "
                   "approach until the force ceiling stops it.", err=True)
        try:
            answer = typer.prompt("Enter to start the approach, 'skip' to skip", default="", show_default=False,
                                  err=True)
        except (typer.Abort, EOFError, KeyboardInterrupt):
            # end of input (no terminal): never approach a specimen nobody confirmed is clamped.  input()
            # has left the prompt's trailing space on stdout with no newline: end that line first
            typer.echo("")
            typer.echo("ceiling: the prompt got no answer (stdin is not a terminal / end of input), so the "
                       "step is skipped; run `bendlab rig check` at a terminal to check the ceiling", err=True)
            return None
        return None if answer.strip().lower() == "skip" else mechanics.Tube.uniform(*STIFF_SPECIMEN_MM)


def _print_step(step) -> None:
    typer.echo(f"{'PASS' if step.ok else 'FAIL'}  {step.title:<22} {step.detail}")


def register(app: typer.Typer) -> None:
    rig_app = typer.Typer(help="The rig on its own: the bring-up checklist.", no_args_is_help=True)
    app.add_typer(rig_app, name="rig")

    @rig_app.command("check")
    def check(
        rig: Path = typer.Option(DEFAULT_RIG, "--rig", help="Rig config (TOML)."),
        set_: Optional[List[str]] = typer.Option(None, "--set", help="Override a config key: KEY=VALUE."),
        json_out: bool = typer.Option(False, "--json", help="Print the report as one JSON object."),
        press_timeout_s: float = typer.Option(30.0, "--press-timeout", help="Wait this long for the press, s."),
    ):
        """Bring-up checklist, one line per step: link, alarms, zero and noise, polarity, jog, homing, ceiling.

        On a real rig it asks (on stderr) for a light press on the platform and for a stiff bar in the vise;
        on the simulator both happen by themselves.  Exit 0 only when every step passes.
        """
        from confkit import ConfigError
        from rig.check import failed_to_open, run_checks
        from rig.launch import open_rig

        config = _load(rig, set_)
        try:
            session = open_rig(config)
        except ConfigError as exc:
            report = failed_to_open(str(exc))
            if json_out:
                print_json(report.to_json_dict())
            else:
                _print_step(report.steps[0])
            raise typer.Exit(EXIT_DEVICE) from None
        with session:
            operator = session.bench_operator or _ConsoleOperator()  # the simulator's hands, or a person
            report = run_checks(session, operator=operator, press_timeout_s=press_timeout_s,
                                on_step=None if json_out else _print_step)
        if json_out:
            print_json(report.to_json_dict())
        else:
            typer.echo("all checks passed" if report.ok else
                       f"{sum(not s.ok for s in report.steps)} of {len(report.steps)} checks failed")
        if not report.ok:
            raise typer.Exit(EXIT_FAILED)

    @app.command("sim")
    def sim(
        rig: Path = typer.Option(DEFAULT_RIG, "--rig", help="Rig config with a [sim] section."),
        set_: Optional[List[str]] = typer.Option(None, "--set", help="Override a config key: KEY=VALUE."),
        json_out: bool = typer.Option(False, "--json", help="One JSON line per device, then serve."),
        duration_s: Optional[float] = typer.Option(None, "--duration", help="Serve this long (wall s), then exit."),
    ):
        """Run only the simulated devices (real servers on loopback / ptys) for other clients."""
        import threading
        import time

        from rig.sim.session import start_simulated_devices

        config = _load(rig, set_)
        if config.sim is None:
            fail(f"{rig}: key 'sim': missing; `bendlab sim` needs a config whose devices are simulated",
                 EXIT_BAD_INPUT)
        try:
            _world, servers = start_simulated_devices(config)
        except (OSError, ValueError) as exc:  # nothing is left running
            hint = "; a port in use? (--set vise.link.port=0 picks a free one)" if isinstance(exc, OSError) else ""
            fail(f"{rig}: key 'sim': cannot start the simulated devices ({exc}){hint}", EXIT_DEVICE)
        try:
            for name, ep in servers.endpoints.items():
                if json_out:
                    print_json(ep.to_json_dict())
                else:
                    where = f"{ep.host}:{ep.port}" if ep.transport == "tcp" else ep.path
                    typer.echo(f"{name}: {ep.transport} {where}"
                               + (f" device id {ep.device_id}" if ep.device_id is not None else "")
                               + f" ({ep.profile})")
            if not json_out:
                typer.echo("serving; Ctrl-C to stop", err=True)
            done = threading.Event()
            deadline = None if duration_s is None else time.monotonic() + duration_s
            while not done.wait(0.2):
                if deadline is not None and time.monotonic() > deadline:
                    break
        except KeyboardInterrupt:
            pass
        finally:
            servers.stop()

    @app.command("bend")
    def bend(
        rig: Path = typer.Option(DEFAULT_RIG, "--rig", help="Rig config (TOML)."),
        diameter: float = typer.Option(..., "--diameter", help="Tube outer diameter D, mm."),
        thickness: float = typer.Option(..., "--thickness", help="Wall thickness t, mm (D/2: solid)."),
        length: float = typer.Option(100.0, "--length", help="Tube length, mm."),
        sample_id: Optional[str] = typer.Option(None, "--sample-id", help="Sample id for the record."),
        set_: Optional[List[str]] = typer.Option(None, "--set", help="Override a config key: KEY=VALUE."),
        json_out: bool = typer.Option(False, "--json", help="Print the result as one JSON object."),
    ):
        """Run one bend test: tare, approach, hold the target force for the dwell, retract."""
        import signal
        import threading

        import mechanics
        from confkit import ConfigError
        from rig.procedure import run_bend_test
        from rig.launch import open_rig
        from rig.session import RigConnectError

        config = _load(rig, set_)
        try:
            tube = mechanics.Tube.uniform(diameter, thickness, length)
            tube.free_part(config.vise.clamp_length_mm)
        except ValueError as exc:
            fail(f"specimen D = {diameter} mm, t = {thickness} mm, length = {length} mm: {exc}", EXIT_BAD_INPUT)
        try:
            session = open_rig(config)
        except RigConnectError as exc:  # a ConfigError too: a device that did not answer
            fail(str(exc), EXIT_DEVICE)
        except ConfigError as exc:  # a [camera] table that cannot work
            fail(str(exc), EXIT_BAD_INPUT)
        stop = threading.Event()
        previous = signal.signal(signal.SIGINT, lambda *_: stop.set())
        try:
            with session:
                if session.specimen_loader is not None:  # the simulator loads it; on a real rig it is clamped
                    session.specimen_loader.load_specimen(tube,
                                                          sample_id=sample_id or f"D{diameter:g}-t{thickness:g}")
                capture = (lambda s: s.camera.capture()) if session.camera is not None else None
                if json_out:
                    record = run_bend_test(session, tube, capture=capture, stop=stop)
                else:
                    from rich.console import Console

                    console = Console(stderr=True)
                    with console.status("connecting") as status:
                        def progress(phase, force_n, position_mm):
                            status.update(f"{phase:<14} force {force_n:8.4f} N   vise {position_mm:8.3f} mm")

                        record = run_bend_test(session, tube, progress=progress, capture=capture, stop=stop)
        finally:
            signal.signal(signal.SIGINT, previous)
        if json_out:
            print_json(record.to_json_dict())
        else:
            _summary(record)
        if record.status != "ok":
            raise typer.Exit(EXIT_FAILED)


def _summary(record) -> None:
    r = record
    sp = r.specimen
    lines = [
        f"status      {r.status} ({r.reason})",
        f"specimen    D {sp['diameter_mm']:g} mm, t {sp['thickness_mm']:g} mm, length {sp['length_mm']:g} mm, "
        f"free {sp['free_length_mm']:g} mm",
        f"target      {r.force_target_n:.4f} N",
    ]
    if r.hold is not None:
        lines.append(f"hold        mean {r.hold.mean_n:.5f} N, max |error| {r.hold.max_abs_error_n:.5f} N, "
                     f"{r.hold.duration_s:.2f} s")
    if r.deflection_mm is not None:
        lines.append(f"deflection  {r.deflection_mm:.3f} mm (vise at {r.position_mm:.3f} mm)")
    if r.settle_time_s is not None:
        lines.append(f"settle      {r.settle_time_s:.2f} s from contact; loop {r.loop_rate_hz:.1f} Hz")
    lines.append(f"retries     {r.retries}")
    if r.sim is not None:
        lines.append(f"sim truth   E0 {r.sim['modulus_mpa']:g} MPa, Einf {r.sim['relaxed_modulus_mpa']:g} MPa, "
                     f"deflection {r.sim['deflection_mm']:.3f} mm, "
                     f"vise carriage now {r.sim['vise_carriage_mm']:.3f} mm")
    typer.echo("\n".join(lines))
