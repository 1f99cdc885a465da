"""`omnizen bag record|info|play|replay|export`: MCAP bags of a run (see docs/recording.md)."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from types import FrameType
from typing import Any

from omnizen.stack.cli.transport_args import add_transport_args, transport_from_args
from omnizen.stack.evaluation.replay import replay_bag
from omnizen.stack.recording.bag import BagReader
from omnizen.stack.recording.player_node import PlayerNode
from omnizen.stack.recording.recorder_node import RecorderNode
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.lifecycle import StopFlag
from omnizen.stack.runtime.params import parse_node_overrides


class _Stop:
    """Set by SIGINT / SIGTERM: a recording or playback ends cleanly, its file complete."""

    def __init__(self) -> None:
        self.event = StopFlag()
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._on_signal)

    def _on_signal(self, _sig: int, _frame: FrameType | None) -> None:
        self.event.set()

    def __call__(self) -> bool:
        return self.event.is_set()


def cmd_record(args: argparse.Namespace) -> int:
    params: dict[str, Any] = {"file": args.output, "topics": args.topics or ["**"], "exclude": args.exclude,
                              "split_size": args.split_size, "split_duration": args.split_duration,
                              "compression": args.compression, "overwrite": args.force}
    stop = _Stop()
    node = RecorderNode(ns=args.ns, transport=transport_from_args(args), params=params)
    t0 = time.monotonic()
    last = t0
    try:
        while not stop() and not (args.duration and time.monotonic() - t0 >= args.duration):
            time.sleep(0.1)
            if time.monotonic() - last >= 5.0:
                last = time.monotonic()
                counts = node.counts()
                print(f"  recording {time.monotonic() - t0:6.1f} s: {sum(counts.values())} messages on "
                      f"{len(counts)} topics", file=sys.stderr)
    finally:
        node.close()
    counts = node.counts()
    print(f"recorded {sum(counts.values())} messages on {len(counts)} topics into "
          f"{', '.join(str(f) for f in node.writer.files)}", file=sys.stderr)
    if args.json:
        print(json.dumps({"files": [str(f) for f in node.writer.files], "topics": counts,
                          "rejected": node.writer.rejected}))
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    summary = BagReader(args.bag).summary()
    print(json.dumps(summary.to_json()) if args.json else summary.format())
    return 0


def cmd_play(args: argparse.Namespace) -> int:
    params: dict[str, Any] = {"file": args.bag, "rate": args.rate, "start": args.start, "topics": args.topics,
                              "loop": args.loop, "clock": args.clock, "delay": args.delay}
    stop = _Stop()
    node = PlayerNode(ns=args.ns, transport=transport_from_args(args), params=params)
    summary = node.reader.summary()
    duration = summary.duration
    if args.clock:  # progress in the stamps' time
        spans = [(t.first_stamp, t.last_stamp) for t in summary.topics.values()]
        duration = max(b for _, b in spans) - min(a for a, _ in spans) if spans else 0.0
    last = [time.monotonic()]

    def progress(t: float, sent: int) -> None:
        if time.monotonic() - last[0] >= 5.0:
            last[0] = time.monotonic()
            print(f"  playing {t:7.1f} / {duration:.1f} s, {sent} messages", file=sys.stderr)

    try:
        node.begin()
        while not stop():
            if node.play_once(stop, progress) == 0 or not node.loop:
                break
    finally:
        node.close()
    print(f"played {node.played} messages ({node.loops} loop{'s' if node.loops != 1 else ''})", file=sys.stderr)
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    overrides = parse_node_overrides(args.param)
    nodes = [n for n in (args.nodes or "").split(",") if n]
    result = replay_bag(args.bag, nodes or None, group_file=args.group, overrides=overrides, out=args.output,
                        progress=sys.stderr)
    print(json.dumps(result.to_json()) if args.json else result.summary())
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from omnizen.stack.recording.plot import plot_bag

    print(f"picture: {plot_bag(args.bag, args.output)}", file=sys.stderr)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="omnizen bag", description=__doc__)
    verbs = p.add_subparsers(dest="verb", metavar="<verb>", required=True)

    r = verbs.add_parser("record", help="record topics into an MCAP bag until Ctrl-C")
    add_transport_args(r)
    r.add_argument("topics", nargs="*", help="key expressions under the namespace (default: all, '**')")
    r.add_argument("-o", "--output", required=True, metavar="FILE.mcap")
    r.add_argument("--exclude", action="append", default=[], metavar="TOPIC", help="not these (repeatable)")
    r.add_argument("--split-size", type=float, default=0.0, metavar="MB", help="start a new file every MB")
    r.add_argument("--split-duration", type=float, default=0.0, metavar="S", help="start a new file every S s")
    r.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd")
    r.add_argument("--force", action="store_true", help="replace an existing bag file")
    r.add_argument("--duration", type=float, default=0.0, metavar="S", help="stop after S wall seconds")
    r.add_argument("--json", action="store_true", help="print what was recorded as JSON")
    r.set_defaults(func=cmd_record)

    i = verbs.add_parser("info", help="topics, types, counts, rates and times of a bag")
    i.add_argument("bag")
    i.add_argument("--json", action="store_true")
    i.set_defaults(func=cmd_info)

    pl = verbs.add_parser("play", help="publish a bag's messages with their timing")
    add_transport_args(pl)
    pl.add_argument("bag")
    pl.add_argument("--rate", type=float, default=1.0, help="x real time (default 1)")
    pl.add_argument("--start", type=float, default=0.0, metavar="S", help="start S s into the bag")
    pl.add_argument("--topics", nargs="+", default=[], help="only these key expressions")
    pl.add_argument("--loop", action="store_true", help="play again and again")
    pl.add_argument("--delay", type=float, default=0.5, metavar="S",
                    help="wait S s before playing, for subscribers to be found (default 0.5)")
    pl.add_argument("--clock", action="store_true",
                    help="drive sim time: publish clock from the stamps (the recorded clock is left out)")
    pl.set_defaults(func=cmd_play)

    rp = verbs.add_parser("replay", help="re-run nodes of a recorded run on its inputs (lockstep) and compare")
    rp.add_argument("bag")
    rp.add_argument("--nodes", help="comma-separated node names (default: the group's estimators)")
    rp.add_argument("--group", help="group file to take the nodes from (default: the group the bag recorded)")
    rp.add_argument("--param", "-p", action="append", default=[], metavar="NODE.KEY=VALUE")
    rp.add_argument("-o", "--output", metavar="FILE.mcap", help="record what the replayed nodes publish")
    rp.add_argument("--json", action="store_true")
    rp.set_defaults(func=cmd_replay)

    pt = verbs.add_parser("plot", help="a PNG of a bag: map and trajectories, and a timeline of its topics")
    pt.add_argument("bag")
    pt.add_argument("-o", "--output", required=True, metavar="FILE.png")
    pt.set_defaults(func=cmd_plot)

    try:
        from omnizen.stack.cli.bag_export_cli import add_export_parser
    except ImportError:
        pass
    else:
        add_export_parser(verbs)
    return p


def main_bag(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "output", None) and args.verb in ("record", "replay") and not str(args.output).endswith(".mcap"):
        raise ConfigError(f"-o {args.output}: a bag's name ends in .mcap")
    return int(args.func(args) or 0)
