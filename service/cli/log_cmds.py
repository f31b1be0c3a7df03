"""``log recover``: rebuild an experiment workbook from its journal (after a crash, or any time)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["register", "run_log_help", "run_recover"]


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("log", help="experiment logs: rebuild a workbook from its journal",
                       description="Work on the logs written by --log (docs/logging.md).")
    log_sub = p.add_subparsers(dest="log_command", metavar="LOG_COMMAND")
    p.set_defaults(handler=run_log_help, log_parser=p)

    r = log_sub.add_parser(
        "recover", help="rebuild the workbook from its journal (after a crash)",
        description="Rebuild the .xlsx of a --log run from its journal (run.xlsx.journal.jsonl), "
        "which is the log's source of truth: after a crash, SIGKILL or power cut it has every "
        "detection up to about the last second.  A torn last line is ignored and reported.  The "
        "workbook is replaced atomically.")
    r.add_argument("journal", metavar="JOURNAL", type=Path,
                   help="the journal (or the workbook itself: its journal is found beside it)")
    r.add_argument("--out", type=Path, default=None, metavar="X.xlsx",
                   help="workbook to write (default: the journal's name without .journal.jsonl)")
    r.add_argument("--row-limit", type=int, default=None, metavar="N",
                   help="rows per Detections sheet including the header (default: Excel's 1048576)")
    r.set_defaults(handler=run_recover)


def run_log_help(args: argparse.Namespace) -> int:
    """``rgbd-detect log`` without a subcommand: its help, exit code 2."""
    args.log_parser.print_help()
    return 2


def run_recover(args: argparse.Namespace) -> int:
    """Rebuild the workbook; prints what it wrote and anything it skipped.  Exit code 0."""
    from segmentation.core.errors import FormatError
    from service.sinks import SinkSettings, build_workbook, journal_path

    journal: Path = args.journal
    if journal.suffix.lower() == ".xlsx":
        journal = journal_path(journal)
    if not journal.is_file():
        raise FormatError(f"{journal}: no such journal (the file beside run.xlsx is "
                          "run.xlsx.journal.jsonl)")
    settings = SinkSettings() if args.row_limit is None else SinkSettings(row_limit=args.row_limit)
    report = build_workbook(journal, args.out, settings=settings)
    print(f"recovered {report.summary()}")
    problems = report.read.describe()
    if problems:
        print(f"warning: {problems}", file=sys.stderr)
    return 0
