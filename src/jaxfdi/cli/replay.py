"""``jaxfdi replay``: the FDI structure of a params file run offline on recorded logs, per
recording its alarms, isolated joints and times (a table or JSON), and a figure of each."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from jaxfdi import io
from jaxfdi.data import calibrate_on_recordings, load_recordings, replay
from jaxfdi.sim.devices import backends_started, configure_cpu
from jaxfdi.sim.params import default_params
from jaxfdi.viz.figures import save_figure
from jaxfdi.viz.replay import replay_figure


def register(sub) -> None:
    p = sub.add_parser(
        "replay",
        help="run the residual generator and detector of a params file on recorded logs: alarms, isolated joints, times",
        description=(
            "Loads the recordings (CSV, NPZ, ROS 2 bags or MCAP; files or folders) on the params' sample time, feeds "
            "their commands and encoder readings sample by sample through the params' residual generator and detector "
            "(jaxfdi.data.replay) and prints per recording the first alarm, the isolated joints, each joint's alarm time "
            "and blocking angle, and, where the recording has fault labels, each faulty joint's first faulty sample and "
            "the delay. With --calibrate, the thresholds first set on fault-free recordings (each joint's largest "
            "healthy window peak, jaxfdi.data.calibrate_on_recordings). With --out, replay.json, one figure per "
            "recording of its residuals, statistics, thresholds and alarms, and with --calibrate the calibrated params "
            "as params.json."
        ),
    )
    p.add_argument("logs", nargs="+", metavar="LOGS", help="recordings: files, bag folders or folders of them (docs/recordings.md)")
    p.add_argument("--params", default=None, metavar="FILE", help="params file, e.g. from jaxfdi identify or tune (default: the built-in defaults)")
    p.add_argument(
        "--calibrate",
        nargs="+",
        default=None,
        metavar="FREE",
        help="fault-free recordings (files or folders) to set the thresholds on before the replay; a recording "
        "labelled faulty is refused; about 3000 for 1e-3 false alarms per recording (docs/recordings.md)",
    )
    p.add_argument("--json", action="store_true", help="print the results as JSON instead of the table")
    p.add_argument("--out", default=None, metavar="DIR", help="folder for replay.json and a figure per recording (default: none)")
    p.set_defaults(func=run)


def results(rec, out) -> list[dict]:
    """Per recording: its file, samples, first alarm (s, None: none), isolated joints (from 1),
    per joint the alarm time and blocking angle, and from fault labels the fault's start and
    the delay to the joint's alarm (s)."""
    rows = []
    t = np.asarray(rec.t[0])
    for b, source in enumerate(rec.source):
        alarm = np.asarray(out.alarm_time[b], np.float64)
        row = dict(
            recording=str(source),
            samples=int(np.sum(rec.mask[b])),
            first_alarm=float(out.first_alarm[b]),
            isolated=[int(j) + 1 for j in np.flatnonzero(np.asarray(out.isolated[b]))],
            alarm_time=alarm.tolist(),
            theta0_hat=np.asarray(out.theta0_hat[b], np.float64).tolist(),
        )
        if rec.fault is not None:
            faulty = np.asarray(rec.fault[b]) > 0
            start = np.where(faulty.any(axis=0), t[np.argmax(faulty, axis=0)], np.inf)
            row["fault_start"] = start.tolist()
            both = np.isfinite(start) & np.isfinite(alarm)
            row["delay"] = np.where(both, np.where(both, alarm, 0.0) - np.where(both, start, 0.0), np.nan).tolist()
        rows.append(row)
    return rows


def table(rows: list[dict]) -> str:
    """The results as a markdown table (times in s, ``-``: none)."""
    s = lambda v: "-" if v is None or not np.isfinite(v) else f"{v:.4g}"  # noqa: E731
    labelled = any("fault_start" in r for r in rows)
    head = "| recording | samples | first alarm (s) | isolated | alarm per joint (s) |" + (" fault start (s) | delay (s) |" if labelled else "")
    lines = [head, "|---" * (head.count("|") - 1) + "|"]
    for r in rows:
        line = f"| {r['recording']} | {r['samples']} | {s(r['first_alarm'])} | {', '.join(map(str, r['isolated'])) or '-'} | {' / '.join(s(v) for v in r['alarm_time'])} |"
        if labelled:
            line += f" {' / '.join(s(v) for v in r.get('fault_start', []))} | {' / '.join(s(v) for v in r.get('delay', []))} |"
        lines.append(line)
    return "\n".join(lines)


def figures(rec, out, params, folder: Path) -> list[Path]:
    """One figure per recording in ``folder``, named after its file (``replay_<index>_<stem>.png``)."""
    written = []
    for b, source in enumerate(rec.source):
        n = int(np.sum(rec.mask[b]))
        fault = None if rec.fault is None else np.asarray(rec.fault[b])[:n]
        unit = "V" if params.generator.offset_estimate else "residual units"
        fig = replay_figure(
            np.asarray(rec.t[b])[:n],
            np.asarray(out.residual[b])[:n],
            np.asarray(out.stat[b])[:n],
            np.asarray(out.alarm[b])[:n],
            np.asarray(params.detector.threshold),
            fault=fault,
            title=f"{source}: {params.generator.name} residual and alarms",
            unit=unit,
        )
        written.append(save_figure(fig, folder / f"replay_{b}_{Path(str(source)).stem}.png"))
    return written


def run(args: argparse.Namespace) -> int:
    if not backends_started():  # in-process callers (tests, notebooks) keep their layout
        configure_cpu()
    params = io.load_params(args.params) if args.params else default_params()
    folder = io.writable_folder(args.out, "--out") if args.out else None  # before the replay, not after it
    if args.calibrate:
        params = calibrate_on_recordings(load_recordings(args.calibrate, dt=float(params.dt)), params)
    rec = load_recordings(args.logs, dt=float(params.dt))
    out = replay(rec, params)
    rows = results(rec, out)
    if args.json:
        print(json.dumps(io.jsonable(rows), indent=1))
    else:
        print(
            f"jaxfdi replay: {len(rows)} recording(s), the {params.generator.name} residual generator"
            + (f" of {args.params}" if args.params else " (defaults)")
            + (
                f", thresholds {np.array2string(np.asarray(params.detector.threshold), precision=4)} from {len(args.calibrate)} fault-free path(s)"
                if args.calibrate
                else ""
            )
        )
        print(table(rows))
    if folder is not None:
        written = [io.save_json(folder / "replay.json", dict(params=args.params, calibrated_on=args.calibrate, recordings=rows))]
        if args.calibrate:
            written.append(io.save_params(folder / "params.json", params, source="jaxfdi replay --calibrate " + " ".join(args.calibrate)))
        written += figures(rec, out, params, folder)
        if not args.json:
            print("written: " + ", ".join(str(w) for w in written))
    return 0
