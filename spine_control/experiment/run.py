"""The experiment on a running graph: bring-up, the motions one after the other, the bag
recorder started before and stopped after them, the analysis (:func:`run_experiment`)."""

from __future__ import annotations

import contextlib
import json
import math
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from spine_control.core.allocation import COIL_LAYOUT
from spine_control.core.params import N_JOINTS
from spine_control.experiment.bag_check import (
    BAG_RECORDER,
    RECORDER_READY_TIMEOUT_S,
    RECORDER_STOP_TIMEOUT_S,
    BagRun,
    bag_summary,
    check_bag,
    read_state_stamps,
    recorder_argv,
    recorder_missing,
)
from spine_control.experiment.evaluation import MotionResult, analyse_motion
from spine_control.experiment.motions import Motion
from spine_control.experiment.observer import GraphRecorder
from spine_control.launch.config import GraphConfig
from spine_control.launch.graph import SpineGraph
from spine_control.launch.probe import GraphProbe
from spine_control.launch.process_group import ChildExited


class GraphFailedError(RuntimeError):
    """The graph did not come up or stopped working during the experiment."""


def start_bag_recorder(
    graph: SpineGraph, observer: GraphRecorder, bag: Path,
    timeout_s: float = RECORDER_READY_TIMEOUT_S,
) -> None:
    """Start ``bag_recorder`` in the graph's group and wait until it records every stream.

    Raises:
        GraphFailedError: the recorder (or a node) exited, or it is not recording in time.
    """
    namespace = graph.config.namespace
    graph.group.start(BAG_RECORDER, recorder_argv(bag, namespace, graph.config.sim_time))
    try:
        # settle_s: our publisher matching the recorder does not yet mean the recorder
        # matched us (discovery is not symmetric); half a second more covers that.
        graph.wait_ready(lambda: not recorder_missing(observer, namespace), timeout_s,
                         settle_s=0.5)
    except ChildExited as error:
        raise GraphFailedError(str(error)) from None
    except TimeoutError:
        log = graph.group[BAG_RECORDER].log_path
        raise GraphFailedError(
            f'bag_recorder does not record {", ".join(recorder_missing(observer, namespace))} '
            f'after {timeout_s:g} s; see {log or "its output"}, or run with --no-bag'
        ) from None


def stop_bag_recorder(
    graph: SpineGraph, bag: Path, timeout_s: float = RECORDER_STOP_TIMEOUT_S
) -> BagRun:
    """SIGINT the recorder (it drains its queue and writes metadata.yaml), wait, check.

    Escalates to SIGTERM/SIGKILL only after ``timeout_s``. Never raises for a bad bag: the
    problem is in :attr:`BagRun.error`.
    """
    import subprocess

    from spine_control.recording.metadata import read_metadata

    group = graph.group
    group.signal(BAG_RECORDER, signal.SIGINT, expected=True)
    with contextlib.suppress(subprocess.TimeoutExpired):
        group[BAG_RECORDER].process.wait(timeout=timeout_s)
    code = group.stop(BAG_RECORDER)
    run = BagRun(bag)
    if not (bag / 'metadata.yaml').is_file():
        run.error = (f'bag_recorder exited with {code} and wrote no {bag}/metadata.yaml; '
                     f'recover it with `bag_recorder --recover {bag}`; its log: '
                     f'{group[BAG_RECORDER].log_path or "above"}')
        return run
    try:
        metadata = read_metadata(bag)
        run.message_counts = {item['topic_metadata']['name']: int(item['message_count'])
                              for item in metadata.get('topics_with_message_count', [])}
        run.state_stamps_s = read_state_stamps(bag, f'{graph.config.namespace}/joint_states')
    except Exception as error:  # rosbags and ruamel raise several types
        run.error = (f'cannot read {bag} back ({error or type(error).__name__}); try '
                     f'`bag_recorder --recover {bag}`')
        return run
    if code != 0:
        run.error = f'bag_recorder exited with {code}; see {group[BAG_RECORDER].log_path}'
    elif not run.state_stamps_s.size:
        run.error = f'{bag} holds no joint_states'
    return run


@dataclass
class ExperimentRun:
    """What :func:`run_experiment` returns.

    Attributes:
        data: the observer's arrays (:meth:`GraphRecorder.arrays`).
        results: one :class:`MotionResult` per motion.
        observer: the (closed) observer.
        bag: the checked bag, or ``None`` without one.
    """

    data: dict[str, np.ndarray]
    results: list[MotionResult]
    observer: GraphRecorder
    bag: BagRun | None = None


def run_experiment(
    config: GraphConfig,
    motions: Sequence[Motion],
    *,
    rest_s: float = 1.0,
    settle_s: float = 0.5,
    ready_timeout_s: float = 60.0,
    progress: bool = True,
    bag: Path | None = None,
) -> ExperimentRun:
    """Bring up the graph, run ``motions`` one after the other, analyse, stop the graph.

    Args:
        config: the graph (lockstep recommended).
        motions: waves to run in order; each is followed by ``rest_s`` of rest.
        rest_s: rest after each motion, sim s.
        settle_s: rest before the first motion, sim s.
        ready_timeout_s: how long the graph may take to come up, wall s.
        progress: print progress lines.
        bag: record the run into this (not yet existing) bag directory with
            ``bag_recorder``, from before the first motion until after the last rest.

    Returns:
        The recorded arrays, one :class:`MotionResult` per motion, the (closed) observer and
        the bag (its problems in :attr:`BagRun.error`, not raised).

    Raises:
        GraphFailedError: a node or the recorder died, the graph or the recorder did not come
            up, or sim time stopped advancing.
    """
    graph = SpineGraph(config)
    observer: GraphRecorder | None = None
    say = print if progress else (lambda *_a, **_k: None)
    try:
        observer = _bring_up(graph, ready_timeout_s, say)
        if bag is not None:
            start_bag_recorder(graph, observer, bag)
            say(f'[spine_demo] recording the bag {bag} (bag_recorder pid '
                f'{graph.group[BAG_RECORDER].pid}: {config.namespace}/* and /diagnostics'
                f'{", /clock stamps" if config.sim_time else ""})', flush=True)
        _wait_sim(graph, observer, _now_or_wait(graph, observer) + settle_s, 'settle', say)
        commands = _perform(graph, observer, motions, rest_s, say)
        observer.recording = False
        bag_run = stop_bag_recorder(graph, bag) if bag is not None else None
        data = observer.arrays()
        if bag_run is not None:
            check_bag(bag_run, data['state_t'], len(motions), config.namespace)
        results = []
        for motion, t_cmd in zip(motions, commands, strict=True):
            stale = observer.stale_reports(t_cmd, t_cmd + motion.duration_s)
            results.append(analyse_motion(data, motion, t_cmd, stale))
        return ExperimentRun(data, results, observer, bag_run)
    finally:
        if observer is not None:
            observer.close()
        codes = graph.stop()
        bad = {name: code for name, code in codes.items() if code not in (0, None)}
        if bad and progress:
            print(f'[spine_demo] node exit codes: {codes}', file=sys.stderr)


def _bring_up(graph: SpineGraph, ready_timeout_s: float, say: Any) -> GraphRecorder:
    """Start the graph, wait until it runs, and start the observer (returned, spinning)."""
    config = graph.config
    graph.start()
    probe = GraphProbe(config.namespace, config.nodes, graph.domain_id)
    try:
        graph.wait_ready(probe.ready, ready_timeout_s)
    except (ChildExited, TimeoutError) as error:
        raise GraphFailedError(str(error)) from None
    finally:
        probe.close()
    say(f'[spine_demo] graph up ({config.mode}, pids {graph.group.pids()})', flush=True)
    observer = GraphRecorder(config.namespace, graph.domain_id)
    observer.start()
    if not observer.wait_for_subscribers():
        observer.close()
        raise GraphFailedError('trajectory_generator does not subscribe to motion_command')
    return observer


def _perform(
    graph: SpineGraph, observer: GraphRecorder, motions: Sequence[Motion], rest_s: float,
    say: Any,
) -> list[float]:
    """Publish each motion and wait out it and its rest; returns the command sim times, s."""
    commands: list[float] = []
    for motion in motions:
        t_cmd = observer.publish_motion(motion.command)
        commands.append(t_cmd)
        say(
            f'[spine_demo] sim t = {t_cmd:7.3f} s: {motion.name} '
            f'{motion.command} ({motion.duration_s:g} s + {rest_s:g} s rest)',
            flush=True,
        )
        _wait_sim(graph, observer, t_cmd + motion.duration_s + rest_s, motion.name, say)
    return commands


def _now_or_wait(graph: SpineGraph, recorder: GraphRecorder, timeout_s: float = 20.0) -> float:
    deadline = time.monotonic() + timeout_s
    while math.isnan(recorder.sim_time_s):
        _check(graph)
        if time.monotonic() > deadline:
            raise GraphFailedError('no joint_states reached the observer')
        time.sleep(0.01)
    return recorder.sim_time_s


def _check(graph: SpineGraph) -> None:
    try:
        graph.check()
    except ChildExited as error:
        raise GraphFailedError(str(error)) from None


def _wait_sim(
    graph: SpineGraph, recorder: GraphRecorder, until_s: float, label: str, say: Any
) -> None:
    """Wait until the plant's sim time reaches ``until_s``; fail if it stops advancing."""
    last_time, last_change = recorder.sim_time_s, time.monotonic()
    last_print = time.monotonic()
    while recorder.sim_time_s < until_s:
        _check(graph)
        now = time.monotonic()
        if recorder.sim_time_s != last_time:
            last_time, last_change = recorder.sim_time_s, now
        elif now - last_change > 10.0:
            raise GraphFailedError(f'sim time stopped at {last_time:.3f} s during {label}')
        if now - last_print >= 1.0:
            last_print = now
            say(_progress_line(recorder, label, until_s), flush=True)
        time.sleep(0.02)


def _progress_line(recorder: GraphRecorder, label: str, until_s: float) -> str:
    position = recorder.state_position[-1] if recorder.state_position else [math.nan] * N_JOINTS
    command = recorder.command[-1] if recorder.command else [0.0] * (2 * N_JOINTS)
    angles = ' '.join(f'{math.degrees(value):+5.2f}' for value in position)
    return (
        f'[spine_demo]   sim t = {recorder.sim_time_s:7.3f} s ({label}, until {until_s:.1f}): '
        f'joints [{angles}] deg, max coil current {max(command):.2f} A'
    )


def motion_summary(result: MotionResult, data: dict[str, np.ndarray],
                   bag: BagRun | None) -> dict[str, Any]:
    """JSON-able summary of one motion; ``bag_window_s`` is its ``report --window`` (s)."""
    summary: dict[str, Any] = {
        'name': result.motion.name,
        'command': result.motion.command,
        'command_sim_s': result.command_sim_s,
        'start_s': result.start_s,
        'tracking': result.tracking.as_dict(),
        'limits': result.limits.as_dict(),
        'stale_reports': result.stale,
        'loop_latency_ms': (None if result.loop_latency_ms is None
                            else dict(zip(('median', 'max'), result.loop_latency_ms,
                                          strict=True))),
        'meets_target': result.meets_target,
    }
    if bag is not None:
        summary['bag_window_s'] = list(bag.window(data, result.tracking.window_s))
    return summary


def save_run(
    path: Path, run: ExperimentRun, config: GraphConfig
) -> None:
    """Write the raw series and the summary (JSON in ``summary``) to an ``.npz`` file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    summary = {
        'mode': config.mode,
        'node_parameters': config.node_parameters,
        'coil_layout': list(COIL_LAYOUT),
        'motions': [motion_summary(result, run.data, run.bag) for result in run.results],
        'bag': bag_summary(run.bag) if run.bag is not None else None,
    }
    np.savez_compressed(path, summary=np.array(json.dumps(summary, default=str)), **run.data)
