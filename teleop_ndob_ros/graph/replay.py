"""A replay run: ``teleop-ndob replay BAG`` (``python -m teleop_ndob_ros.graph.replay``).

The ``ros2 bag play`` flags (:func:`add_replay_arguments`), the process's Fast DDS profile,
and the run itself (:func:`run_replay_cli`): one
:class:`~teleop_ndob_ros.nodes.replay.ReplayNode` in its own context, spun until the bag is
played, then the acknowledgement report on stderr.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import threading
from collections.abc import Iterator, Sequence
from typing import Any

from ..nodes.playback import ReplayError, ReplayOptions
from ..nodes.replay import ReplayNode
from .replay_flags import add_replay_arguments

#: The Fast DDS profile of the ``replay`` command's own process (Fast DDS 2.x reads the file
#: named by :data:`PROFILES_ENV` when its first participant is created): reliable writers
#: send a heartbeat every 10 ms instead of every 3 s, so subscribers acknowledge, and each
#: pacing checkpoint ends, within milliseconds. A user's own profile file is left alone.
FASTDDS_PROFILE_XML = """<?xml version="1.0" encoding="UTF-8" ?>
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <data_writer profile_name="teleop_replay_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod><sec>0</sec><nanosec>10000000</nanosec></heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
"""
PROFILES_ENV = 'FASTRTPS_DEFAULT_PROFILES_FILE'


@contextlib.contextmanager
def fast_heartbeat_profile() -> Iterator[str | None]:
    """While open, :data:`PROFILES_ENV` names a temporary file holding
    :data:`FASTDDS_PROFILE_XML`, for the participants this process creates meanwhile (and
    the children it starts); yields the file, or None when the user set a profile file, which
    is then left alone. Used by the ``replay`` command and by the recorder benchmark's
    publisher (scripts/bench_recorder.py), which plays messages as a player does."""
    if os.environ.get(PROFILES_ENV) or os.environ.get('FASTDDS_DEFAULT_PROFILES_FILE'):
        yield None
        return
    import tempfile

    fd, path = tempfile.mkstemp(prefix='teleop-replay-', suffix='.xml')
    with os.fdopen(fd, 'w') as f:
        f.write(FASTDDS_PROFILE_XML)
    os.environ[PROFILES_ENV] = path
    try:
        yield path
    finally:
        os.environ.pop(PROFILES_ENV, None)
        os.unlink(path)


def options_from_args(args: argparse.Namespace) -> ReplayOptions:
    return ReplayOptions(rate=args.rate, loop=args.loop, topics=tuple(args.topics),
                         exclude_topics=tuple(args.exclude_topics), remap=tuple(args.remap),
                         clock_hz=args.clock, start_offset_s=args.start_offset,
                         start_paused=args.start_paused,
                         wait_for_subscribers_s=args.wait_for_subscribers,
                         wait_for_all_acked_ms=args.wait_for_all_acked, delay_s=args.delay)


def _watch_stdin(player: ReplayNode) -> None:
    def run() -> None:
        for line in sys.stdin:
            del line
            player.resume()
            return
    threading.Thread(target=run, name='replay-stdin', daemon=True).start()


def run_replay_cli(args: argparse.Namespace) -> int:
    """``teleop-ndob replay``: play, spin until done (or forever with ``--loop``)."""
    options = options_from_args(args)
    if args.domain_id is not None and not 0 <= args.domain_id <= 232:
        raise ReplayError(f'--domain-id {args.domain_id}: expected 0..232')
    with fast_heartbeat_profile():
        return _play(args, options)


def _play(args: argparse.Namespace, options: ReplayOptions) -> int:
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    ctx = Context()
    init_kw: dict[str, Any] = {'context': ctx}
    if args.domain_id is not None:
        init_kw['domain_id'] = args.domain_id
    rclpy.init(**init_kw)
    player: ReplayNode | None = None
    executor = SingleThreadedExecutor(context=ctx)
    try:
        player = ReplayNode(args.bag, options=options, context=ctx,
                            on_note=lambda line: print(f'replay: {line}', file=sys.stderr,
                                                       flush=True))
        executor.add_node(player)
        span = (player.end_ns - player.start_ns) / 1e9
        print(f'replay: {args.bag}: {len(player.replay_topics)} topics, {span:.3f} s at rate '
              f'{options.rate:g}', file=sys.stderr, flush=True)
        if options.start_paused:
            p = player
            signal.signal(signal.SIGUSR1, lambda *_: p.resume())
            _watch_stdin(player)
            print(f'replay: paused; press Enter or send SIGUSR1 (kill -USR1 {os.getpid()}) '
                  'to start', file=sys.stderr, flush=True)
        player.start()
        while not player.done.is_set():
            executor.spin_once(timeout_sec=0.05)
        if player.error is not None:
            raise ReplayError(f'replay stopped: {player.error}')
        total = sum(player.published.values())
        print(f'replay: published {total} messages', file=sys.stderr, flush=True)
        for line in player.ack_report():
            print(f'replay: {line}', file=sys.stderr, flush=True)
        if player.paced_s > 0.05:
            print(f'replay: held back {player.paced_s:.2f} s waiting for acknowledgements',
                  file=sys.stderr, flush=True)
        if options.clock_hz > 0:
            print(f'replay: /clock: {player.clock_ticks} ticks at up to {options.clock_hz:g} Hz'
                  f', {player.clock_skipped} skipped as late (the player was busy)',
                  file=sys.stderr, flush=True)
        return 0
    except (KeyboardInterrupt, ExternalShutdownException):
        return 130
    finally:
        if player is not None:
            executor.remove_node(player)
            player.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown(context=ctx)  # type: ignore[attr-defined]


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m teleop_ndob_ros.graph.replay BAG [flags]``."""
    from ..argtypes import OneLineParser
    from ..bag.errors import BagError

    parser = OneLineParser(prog='python -m teleop_ndob_ros.graph.replay',
                           description=__doc__.split('\n\n')[0])
    add_replay_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run_replay_cli(args)
    except (ReplayError, BagError, OSError) as exc:
        print(f'replay: error: {exc}', file=sys.stderr, flush=True)
        return 2


if __name__ == '__main__':
    sys.exit(main())
