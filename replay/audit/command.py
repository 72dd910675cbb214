"""``mrac-telemetry audit``: write report.json, report.html and report.md for each log.

    mrac-telemetry audit LOG [LOG ...] [--config F | --set K=V ...] --out DIR [--json]
    mrac-telemetry audit --compare A B [--config F | --set K=V ...] --out DIR

LOG is anything the replay commands read (.mcap, .rrd, a seed .csv, ``scenario:NAME[:SEED]``)
or a run folder (its run.mcap, else its run.rrd). Each log's files go to DIR/<log name>/ (the
folder's name for a run folder or a run.mcap/run.rrd inside one, else the file's stem). With
--config/--set every report also judges the log under that config (shadow and resimulate); a
``scenario:`` log is simulated under it instead.
--compare renders two audits side by side into DIR/compare/: two logs, or, when A and B are the
same log and a new config is given, the recording against its closed-loop resimulation under
that config. --out is checked to be writable before any log is read.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

from mrac_telemetry.cli_support import EXIT_OK, add_config_options, config_from_args
from mrac_telemetry.config import load_config
from mrac_telemetry.errors import AuditUsageError, LogFormatError

from ..loader import SCENARIO_PREFIX, open_log

REPORT_FILES = ("report.json", "report.html", "report.md")


# ----------------------------------------------------------------------------- inputs


def resolve_log_path(spec: str) -> str:
    """A run folder becomes its run.mcap (else run.rrd); anything else is passed through."""
    path = Path(spec)
    if path.is_dir():
        for name in ("run.mcap", "run.rrd"):
            if (path / name).is_file():
                return str(path / name)
        raise LogFormatError("the folder holds neither run.mcap nor run.rrd", path=str(path))
    return spec


def log_name(spec: str) -> str:
    """The output folder name of a log: a run folder's name, else the file's stem."""
    path = Path(spec)
    if spec.startswith("scenario:"):
        return spec.replace(":", "-")
    if path.is_dir():
        return path.resolve().name
    if path.stem == "run" and path.parent.name:
        return path.resolve().parent.name
    return path.stem or path.name


def writable_out(out: str) -> Path:
    """Create --out (and parents) and prove a file can be written there; else a clear error."""
    path = Path(out)
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".audit-write-check-"):
            pass
    except OSError as exc:
        raise AuditUsageError(f"--out {out}: cannot write there ({exc.strerror or exc})") from None
    return path


def _unique(names: list[str]) -> list[str]:
    seen: dict[str, int] = {}
    out = []
    for name in names:
        seen[name] = seen.get(name, 0) + 1
        out.append(name if seen[name] == 1 else f"{name}-{seen[name]}")
    return out


def _given_config(args) -> bool:
    return args.config is not None or bool(args.overrides)


def _open(spec: str, args):
    """The log; a ``scenario:`` spec is simulated under --config/--set (then not a new config)."""
    if spec.startswith(SCENARIO_PREFIX):
        return open_log(spec, base=config_from_args(args) if _given_config(args) else None)
    log_cfg = load_config(args.log_config) if args.log_config else None
    return open_log(resolve_log_path(spec), log_cfg)


def _new_config(args, log):
    if not _given_config(args) or log.source.startswith("scenario:"):
        return None
    return config_from_args(args, default=log.config)


# ----------------------------------------------------------------------------- outputs


def _renderers():
    """C2's renderers, imported when first needed (None when they are not installed)."""
    try:
        from .html import render_html
        from .markdown import render_markdown
    except ImportError:
        return None
    return render_html, render_markdown


def write_report(report: dict, folder: Path) -> list[str]:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "report.json").write_text(json.dumps(report, allow_nan=False, ensure_ascii=False) + "\n", "utf-8")
    written = ["report.json"]
    renderers = _renderers()
    if renderers is not None:
        render_html, render_markdown = renderers
        (folder / "report.html").write_text(render_html(report), "utf-8")
        (folder / "report.md").write_text(render_markdown(report), "utf-8")
        written += ["report.html", "report.md"]
    return written


def _summary(report: dict, folder: Path, files: list[str]) -> dict:
    return {
        "log": report["log"]["path"],
        "dir": str(folder),
        "files": files,
        "decisions": len(report["decisions"]),
        "counts": report["counts"],
        "missed_faults": len(report["missed_faults"]),
        "damage": report["log"]["damage"]["statement"],
    }


# ----------------------------------------------------------------------------- commands


def cmd_audit(args: argparse.Namespace) -> int:
    from .analysis import audit, audit_file

    if args.compare and args.logs:
        raise AuditUsageError("give either LOG ... or --compare A B, not both")
    if not args.compare and not args.logs:
        raise AuditUsageError("nothing to audit: give one or more LOGs or --compare A B")
    out = writable_out(args.out)
    if args.compare:
        return _compare(args, out)
    summaries = []
    for spec, name in zip(args.logs, _unique([log_name(s) for s in args.logs])):
        if spec.startswith(SCENARIO_PREFIX) or _given_config(args) or args.log_config:
            log = _open(spec, args)
            report = audit(log, _new_config(args, log), margins=not args.no_margins)
        else:  # a file: a simulated MCAP log is read chunk by chunk (memory flat in its length)
            report = audit_file(resolve_log_path(spec), margins=not args.no_margins)
        folder = out / name
        files = write_report(report, folder)
        summaries.append(_summary(report, folder, files))
        if not args.json:
            counts = report["counts"]
            print(
                f"{spec}: {len(report['decisions'])} decision(s) "
                f"({counts['justified']} justified, {counts['tolerable']} tolerable, {counts['false']} false, "
                f"{counts['premature']} premature, {counts['unlabelled']} unlabelled interventions), "
                f"{len(report['missed_faults'])} missed fault(s); {report['log']['damage']['statement']} "
                f"-> {folder}/{{{','.join(files)}}}"
            )
    if args.json:
        print(json.dumps({"command": "audit", "reports": summaries}, indent=2, allow_nan=False))
    return EXIT_OK


def _compare(args, out: Path) -> int:
    import attrs

    from .analysis import audit

    a_spec, b_spec = args.compare
    a_log = _open(a_spec, args)
    new_cfg = _new_config(args, a_log)
    same = os.path.realpath(resolve_log_path(a_spec)) == os.path.realpath(resolve_log_path(b_spec))
    if same and new_cfg is not None:
        from ..engine import resimulate

        rs = resimulate(a_log, new_cfg)
        b_log = attrs.evolve(
            a_log,
            source=f"{a_log.source} resimulated under {new_cfg.name} ({new_cfg.hash[:12]})",
            samples=rs.samples,
            events=rs.events,
            config=new_cfg,
            windows=[],
            gaps=[],
            damage=None,
        )
        a = audit(a_log, margins=not args.no_margins)
        b = audit(b_log, margins=not args.no_margins)
    else:
        b_log = _open(b_spec, args)
        a = audit(a_log, new_cfg, margins=not args.no_margins)
        b = audit(b_log, _new_config(args, b_log), margins=not args.no_margins)
    folder = out / "compare"
    folder.mkdir(parents=True, exist_ok=True)
    for side, report in (("a", a), ("b", b)):
        (folder / f"{side}.json").write_text(json.dumps(report, allow_nan=False, ensure_ascii=False) + "\n", "utf-8")
    files = ["a.json", "b.json"]
    try:
        from .compare import render_compare_html, render_compare_markdown
    except ImportError:
        render_compare_html = render_compare_markdown = None
    if render_compare_html is not None:
        (folder / "report.html").write_text(render_compare_html(a, b), "utf-8")
        (folder / "report.md").write_text(render_compare_markdown(a, b), "utf-8")
        files += ["report.html", "report.md"]
    summary = {"command": "audit --compare", "a": _summary(a, folder, files), "b": _summary(b, folder, files)}
    if args.json:
        print(json.dumps(summary, indent=2, allow_nan=False))
    else:
        print(f"compared {a['log']['path']} with {b['log']['path']} -> {folder}/{{{','.join(files)}}}")
    return EXIT_OK


def register_audit(sub) -> None:
    """Add ``audit`` to the CLI."""
    p = sub.add_parser("audit", help="post-test reset audit: report.json, report.html, report.md per log")
    p.add_argument(
        "logs", nargs="*", metavar="LOG", help="a .mcap, .rrd or seed .csv log, a run folder, or scenario:NAME[:SEED]"
    )
    p.add_argument(
        "--compare",
        nargs=2,
        metavar=("A", "B"),
        default=None,
        help="two logs side by side (the same log twice with --config/--set: recording vs resimulation)",
    )
    add_config_options(p)
    p.add_argument(
        "--log-config", default=None, metavar="F", help="the config a CSV log was recorded with (default: seed)"
    )
    p.add_argument("--out", required=True, metavar="DIR", help="reports go to DIR/<log name>/")
    p.add_argument("--no-margins", action="store_true", help="skip the margin search (faster)")
    p.add_argument("--json", action="store_true", help="print one JSON summary")
    p.set_defaults(func=cmd_audit)
