"""``spine_demo`` records a real rosbag2 bag of its run, and the report from that bag shows
the numbers the demo printed.

One short demo run (the in-phase swing at 2 Hz, 3 cycles: a 0.5 s full-amplitude window,
the shortest run with one; at 1 Hz 3 cycles take twice the sim time) as a subprocess in this
module's own ROS domain with LOCALHOST discovery; every test reads what it left: the bag
(with ``rosbags`` and, independently, the ``mcap`` package's ROS 2 decoder), the ``.npz``
and the demo's output. The bag-directory rules are checked without a graph.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from ros_harness import domain_id_for, isolated_environment
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from spine_control.analysis import analyze, report
from spine_control.analysis.report_plots import find_line
from spine_control.core.actuator import default_torque_map
from spine_control.core.allocation import COIL_LAYOUT
from spine_control.core.params import load_spine_params
from spine_control.experiment import bag_check, cli, evaluation, motions
from spine_control.recording.metadata import read_metadata
from spine_control.recording.reader import load_run

DOMAIN_ID = domain_id_for(__file__)
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
STATES = '/spine/joint_states'
REFERENCE = '/spine/joint_reference'
CURRENTS = '/spine/coil_currents'
MOTION = '/spine/motion_command'
TORQUES = '/spine/joint_torque_command'
COMMANDS = '/spine/coil_current_command'
LATENCY = '/spine/loop_latency'
STREAMS = [f'/spine/{name}' for name in bag_check.RECORDED_STREAMS]
FREQUENCY_HZ = 2.0
CYCLES = 3
DEMO_ARGS = ('--only', 'swing', '--frequency-hz', str(FREQUENCY_HZ), '--cycles', str(CYCLES),
             '--rest-s', '0.1', '--quiet')
DEMO_TIMEOUT_S = 300.0
"""Generous: lockstep runs as fast as 2 shared cores allow (typically 30-60 s here)."""


@dataclass(frozen=True)
class DemoRun:
    """What the demo subprocess left behind."""

    bag: Path
    npz: Path
    logs: Path
    stdout: str
    summary: dict[str, Any]
    arrays: dict[str, np.ndarray]


def run_demo(tmp: Path) -> DemoRun:
    """Run ``spine_demo`` once; SIGTERM (it stops its graph), then SIGKILL on a timeout."""
    bag, npz, logs = tmp / 'bag', tmp / 'run.npz', tmp / 'logs'
    argv = [sys.executable, '-m', 'spine_control.experiment.cli', *DEMO_ARGS, '--domain-id',
            str(DOMAIN_ID), '--output', str(npz), '--bag', str(bag), '--log-dir', str(logs)]
    process = subprocess.Popen(argv, env=isolated_environment(DOMAIN_ID), text=True,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               start_new_session=True)
    try:
        stdout, _ = process.communicate(timeout=DEMO_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        process.send_signal(signal.SIGTERM)
        try:
            stdout, _ = process.communicate(timeout=30.0)
        except subprocess.TimeoutExpired:
            process.kill()
            stdout, _ = process.communicate()
        pytest.fail(f'spine_demo did not finish in {DEMO_TIMEOUT_S:g} s:\n{stdout[-3000:]}')
    if process.returncode != 0:
        pytest.fail(f'spine_demo exited with {process.returncode}:\n{stdout[-3000:]}')
    with np.load(npz, allow_pickle=False) as saved:
        arrays = {key: np.asarray(saved[key]) for key in saved.files if key != 'summary'}
        summary = json.loads(str(saved['summary']))
    return DemoRun(bag, npz, logs, stdout, summary, arrays)


@pytest.fixture(scope='module')
def run(tmp_path_factory: pytest.TempPathFactory) -> DemoRun:
    return run_demo(tmp_path_factory.mktemp('demo'))


# --------------------------------------------------------------------------- reading


def read_rosbags(bag: Path) -> dict[str, list[tuple[int, Any]]]:
    """Every message by topic, (receive stamp ns, message), via rosbags."""
    out: dict[str, list[tuple[int, Any]]] = {}
    with Reader(bag) as reader:
        for connection, timestamp, data in reader.messages():
            msg = TYPESTORE.deserialize_cdr(data, connection.msgtype)
            out.setdefault(connection.topic, []).append((timestamp, msg))
    return out


def read_mcap(bag: Path) -> dict[str, list[tuple[int, Any]]]:
    """Every message by topic, (log time ns, decoded), via the mcap package's ROS 2 decoder."""
    out: dict[str, list[tuple[int, Any]]] = {}
    for name in read_metadata(bag)['relative_file_paths']:
        with (bag / name).open('rb') as stream:
            reader = make_reader(stream, decoder_factories=[DecoderFactory()])
            assert reader.get_summary() is not None, f'{name}: no MCAP summary (not closed)'
            for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
                out.setdefault(channel.topic, []).append((message.log_time, decoded))
    return out


def stamp_s(msg: Any) -> float:
    """Header stamp, s, computed as the demo's observer does."""
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


@pytest.fixture(scope='module')
def mcap_messages(run: DemoRun) -> dict[str, list[tuple[int, Any]]]:
    return read_mcap(run.bag)


# --------------------------------------------------------------------------- tests: ROS-free


def test_an_existing_bag_directory_you_name_is_refused(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture) -> None:
    bag = tmp_path / 'bag'
    bag.mkdir()
    (bag / 'metadata.yaml').write_text('not read\n')
    argv = ['--bag', str(bag), '--output', str(tmp_path / 'run.npz'), '--domain-id', '1']
    assert cli.main(argv) == 2  # before any graph is started
    error = capsys.readouterr().err
    assert f'{bag} exists already' in error and '--replace-bag' in error
    assert (bag / 'metadata.yaml').exists()


def test_only_a_bag_is_ever_replaced(tmp_path: Path) -> None:
    bag = tmp_path / 'old_bag'
    bag.mkdir()
    (bag / 'old_bag_0.mcap').write_bytes(b'')  # a killed recorder's bag: no metadata yet
    bag_check.prepare_bag_dir(bag, replace=True)
    assert not bag.exists()
    other = tmp_path / 'notes'
    other.mkdir()
    (other / 'keep.txt').write_text('mine')
    with pytest.raises(bag_check.BagDirectoryError, match='not a bag'):
        bag_check.prepare_bag_dir(other, replace=True)
    assert (other / 'keep.txt').read_text() == 'mine'
    fresh = tmp_path / 'deeper' / 'bag'
    bag_check.prepare_bag_dir(fresh, replace=False)
    assert fresh.parent.is_dir() and not fresh.exists()  # the recorder creates it


def test_recorder_command_line_records_the_namespace_with_sim_time() -> None:
    argv = bag_check.recorder_argv(Path('b'), '/spine', sim_time=True)
    assert argv[1:] == ['-m', 'spine_control.nodes.bag_recorder', '-o', 'b', '--use-sim-time']
    other = bag_check.recorder_argv(Path('b'), '/robot', sim_time=False)
    assert '/robot/motion_command' in other and '/diagnostics' in other
    assert '/robot/loop_latency' in other and '/robot/coil_current_command' in other
    assert '--use-sim-time' not in other


def test_demo_command_line_picks_the_graph(capsys: pytest.CaptureFixture) -> None:
    parser = cli.build_parser()
    default = cli.graph_config(parser.parse_args([]))
    assert default.mode == 'lockstep' and not default.emulator
    serial = cli.graph_config(parser.parse_args(['--emulator', '--rate-hz', '1000',
                                                  '--time-scale', '0.1']))
    assert serial.mode == 'paced' and serial.emulator and serial.plant_node == 'hw_bridge'
    assert serial.time_scale == 0.1 and serial.sim_time  # the nodes on the MCU's /clock
    with pytest.raises(SystemExit):
        cli.main(['--time-scale', '0.1'])  # slow motion is for the emulated MCU only
    assert 'only with --emulator' in capsys.readouterr().err


PACED_ORIGIN_S = 1_797_539_987.314
"""A paced plant's stamps: wall time (the origin of a real run on this machine)."""


def observed(origin_s: float, cycles: float, *, reference_shift_s: float = 0.0,
             error_fraction: float = 0.02) -> tuple[dict[str, np.ndarray], motions.Motion, float]:
    """What the observer records of one swing: 1 kHz states from ``origin_s`` tracking a
    500 Hz reference (its stamps ``reference_shift_s`` off the states' grid, as a paced
    generator's own timer) with a constant error; commands stamped with the state they
    answer. Returns the arrays, the motion and the command's time."""
    from spine_control.core.trajectory import WaveMotion

    motion = motions.paper_motions(cycles=cycles)[0]
    commanded = origin_s + 0.5
    wave = WaveMotion(motion.amplitude_rad, motion.frequency_hz, motion.phase_shift_rad,
                      cycles=cycles, start_time=commanded + 0.0105)
    span = 1.0 + motion.duration_s + 1.0
    state_t = origin_s + np.arange(round(span * 1000)) / 1000.0
    ref_t = origin_s + reference_shift_s + np.arange(round(span * 500)) / 500.0
    reference = [wave.sample(t) for t in ref_t]
    positions = np.array([wave.sample(t).positions for t in state_t])
    commands = np.zeros((state_t.size, 10))
    received_with = np.searchsorted(state_t, ref_t, side='right') - 1
    return {
        'state_t': state_t,
        'state_position': positions - error_fraction * motion.amplitude_rad,
        'ref_t': ref_t,
        'ref_state_t': np.where(received_with >= 0, state_t[np.maximum(received_with, 0)],
                                np.nan),
        'ref_position': np.array([sample.positions for sample in reference]),
        'ref_velocity': np.array([sample.velocities for sample in reference]),
        'torque_t': state_t, 'torque': np.zeros((state_t.size, 5)),
        'command_t': state_t, 'command': commands,
        'current_t': state_t, 'current': commands,
        'latency_t': state_t[::100], 'latency': np.full(state_t[::100].size, 0.003),
    }, motion, commanded


def test_paced_wall_clock_stamps_give_the_lockstep_analysis() -> None:
    """The analysis depends on the plant's stamps only through their differences: a paced
    run's wall-clock stamps (1.8e9 s) give the numbers of the same run stamped from 0."""
    results = []
    for origin in (0.0, PACED_ORIGIN_S):
        data, motion, commanded = observed(origin, 5.0, reference_shift_s=0.0003)
        result = evaluation.analyse_motion(data, motion, commanded)
        results.append((origin, result))
    (_, lockstep), (origin, paced) = results
    assert paced.start_s - origin == pytest.approx(lockstep.start_s, abs=1e-6)
    assert np.subtract(paced.tracking.window_s, origin) == pytest.approx(
        lockstep.tracking.window_s, abs=1e-6)
    assert paced.tracking.samples == lockstep.tracking.samples == 3000
    np.testing.assert_allclose(paced.tracking.rms_error_percent, 2.0, rtol=1e-3)
    np.testing.assert_allclose(paced.tracking.rms_error_percent,
                               lockstep.tracking.rms_error_percent, rtol=1e-6)
    assert paced.loop_latency_ms == pytest.approx((3.0, 3.0))
    assert 'loop latency (state -> application' in evaluation.format_result(paced)


@pytest.mark.parametrize('origin', [0.0, PACED_ORIGIN_S], ids=['lockstep', 'paced'])
def test_a_motion_that_is_all_ramp_is_measured_as_a_whole(origin: float) -> None:
    """``--cycles 2`` with one-period ramps has no full-amplitude part (an instant, which a
    paced reference off the states' grid never hits): the whole motion is measured."""
    data, motion, commanded = observed(origin, 2.0, reference_shift_s=0.0003)
    assert evaluation.analysis_ramp_cycles(2.0, 1.0) == 0.0
    assert evaluation.analysis_ramp_cycles(3.0, 1.0) == 1.0
    assert evaluation.analysis_ramp_cycles(0.0, 1.0) == 1.0
    result = evaluation.analyse_motion(data, motion, commanded)
    begin, end = result.tracking.window_s
    assert (begin - result.start_s, end - result.start_s) == pytest.approx((0.0, 2.0))
    assert result.tracking.samples == 2000
    np.testing.assert_allclose(result.tracking.rms_error_percent, 2.0, rtol=1e-3)


def test_states_and_references_on_two_clocks_are_refused() -> None:
    """A paced plant that dropped 4 s of steps stamps 4 s behind the generator's wall clock:
    refused, naming the offset. An observer that fell behind on the states for a while
    (its newest states still queued when references arrived) is no reason to refuse."""
    data, motion, commanded = observed(PACED_ORIGIN_S, 3.0)
    behind = {key: data[key] - 4.0 for key in ('state_t', 'ref_state_t')}
    with pytest.raises(ValueError, match=r'joint_reference is stamped \+4\.00\d s from the '
                                         r'joint_states received with it.*two clocks'):
        evaluation.analyse_motion(data | behind, motion, commanded - 4.0)
    late = data['ref_state_t'].copy()
    late[late.size // 2:] -= 0.7  # the second half of the run: states 0.7 s behind
    result = evaluation.analyse_motion(data | {'ref_state_t': late}, motion, commanded)
    np.testing.assert_allclose(result.tracking.rms_error_percent, 2.0, rtol=1e-3)
    assert evaluation.reference_lead_s(data, commanded) == pytest.approx(0.0, abs=1e-3)


# --------------------------------------------------------------------------- tests: the run


def test_demo_says_where_the_bag_is_and_finds_nothing_missing(run: DemoRun) -> None:
    assert f'[spine_demo] bag: {run.bag} (' in run.stdout
    assert 'none missing against the observer' in run.stdout
    assert f'spine_analyze report {run.bag} --window ' in run.stdout
    assert (run.bag / 'metadata.yaml').is_file()
    bag = run.summary['bag']
    assert bag['error'] == '' and bag['missing_states'] == 0
    assert 'closed' in (run.logs / 'bag_recorder.log').read_text()  # stopped by SIGINT


def test_bag_opens_with_rosbags_and_with_the_mcap_decoder(
        run: DemoRun, mcap_messages: dict[str, list[tuple[int, Any]]]) -> None:
    metadata = read_metadata(run.bag)
    assert metadata['version'] == 9 and metadata['storage_identifier'] == 'mcap'
    by_rosbags = read_rosbags(run.bag)
    for topic in (*STREAMS, MOTION, '/diagnostics'):
        assert by_rosbags.get(topic), f'{topic} not recorded'
        assert len(mcap_messages[topic]) == len(by_rosbags[topic]), topic
    for key in (STATES, REFERENCE):
        assert [(stamp_s(msg), list(msg.position)) for _, msg in by_rosbags[key]] == [
            (stamp_s(msg), list(msg.position)) for _, msg in mcap_messages[key]], key
    # The first motion is in the bag: the recorder was ready before it was published.
    [(_, motion)] = by_rosbags[MOTION]
    assert list(motion.data) == pytest.approx(run.summary['motions'][0]['command'])
    # --use-sim-time: receive stamps are on /clock (a few sim seconds), not the wall clock.
    states = by_rosbags[STATES]
    receive_s = np.array([t for t, _ in states]) * 1e-9
    header_s = np.array([stamp_s(msg) for _, msg in states])
    assert receive_s.max() < 1e6
    # The recorder's /clock may trail the plant while it is busy (a loaded machine): close
    # in general, never seconds apart.
    lag = np.abs(receive_s - header_s)
    assert np.median(lag) < 0.05 and lag.max() < 1.0, (np.median(lag), lag.max())


def test_bag_holds_every_joint_state_the_demo_saw(
        run: DemoRun, mcap_messages: dict[str, list[tuple[int, Any]]]) -> None:
    bag_ns = np.array([msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
                       for _, msg in mcap_messages[STATES]])
    seen_ns = np.round(run.arrays['state_t'] * 1e9).astype(np.int64)
    # The recorder and the demo's observer are independent subscribers: the observer starts
    # before the recorder (the demo waits for the recorder) and stops before it (the
    # recorder is stopped after the last rest). So the counts are compared over the span
    # both cover, where each must hold every state the plant published: the same stamps.
    begin, end = max(bag_ns[0], seen_ns[0]), min(bag_ns[-1], seen_ns[-1])
    in_bag = bag_ns[(bag_ns >= begin) & (bag_ns <= end)]
    in_npz = seen_ns[(seen_ns >= begin) & (seen_ns <= end)]
    assert in_bag.size == in_npz.size > 1000
    np.testing.assert_array_equal(in_bag, in_npz)
    counts = {item['topic_metadata']['name']: item['message_count']
              for item in read_metadata(run.bag)['topics_with_message_count']}
    assert bag_ns.size == counts[STATES] == run.summary['bag']['joint_states']
    # Nothing lost inside the bag either: one state per plant step (1 ms), no gap.
    steps = np.diff(bag_ns)
    assert steps.min() > 0 and steps.max() == np.median(steps) == 1_000_000


def test_commands_are_stamped_with_the_state_they_answer(
        run: DemoRun, mcap_messages: dict[str, list[tuple[int, Any]]]) -> None:
    """The control path as recorded: both commands JointStates stamped with a joint state's
    stamp (zero only for stale-input zeros), the torque command with its look-up angle;
    ``loop_latency`` recorded; the observer timed its commands the same way."""
    types = {item['topic_metadata']['name']: item['topic_metadata']['type']
             for item in read_metadata(run.bag)['topics_with_message_count']}
    assert types[TORQUES] == types[COMMANDS] == 'sensor_msgs/msg/JointState'
    assert types[LATENCY] == 'std_msgs/msg/Float64'
    state_ns = {msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
                for _, msg in mcap_messages[STATES]}
    for topic, names, width in ((TORQUES, [f'joint_{j}' for j in range(1, 6)], 5),
                                (COMMANDS, list(COIL_LAYOUT), 10)):
        messages = [msg for _, msg in mcap_messages[topic]]
        assert all(list(msg.name) == names and len(msg.effort) == width for msg in messages)
        answers = [bool(msg.header.stamp.sec or msg.header.stamp.nanosec) for msg in messages]
        stamped = [msg for msg, answer in zip(messages, answers, strict=True) if answer]
        stamps = {msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec for msg in stamped}
        # (The recorder may have subscribed the commands before the states.)
        stamps = {ns for ns in stamps if min(state_ns) <= ns <= max(state_ns)}
        assert len(stamps) > 1000 and stamps <= state_ns, (
            f'{topic}: stamps that are no joint state\'s')
        assert not any(any(msg.effort) for msg, answer in zip(messages, answers, strict=True)
                       if not answer), f'{topic}: an unstamped command that is not a stop'
        if topic == TORQUES:
            assert all(len(msg.position) == 5 for msg in stamped)
    latencies = np.array([msg.data for _, msg in mcap_messages[LATENCY]])
    assert latencies.size > 0 and np.all(np.isfinite(latencies)) and latencies.min() >= 0.0
    # The observer: stamped commands at their stamps, the rest at the latest state's (NaN
    # before its first state); within the states it saw, every time is one of theirs.
    # (The observer can miss a state now and then: the plant's writer keeps 10 samples, and
    # an observer that falls further behind for a moment loses the oldest; the bag, recorded
    # with its own deep queue, has them all, as checked above.)
    seen = run.arrays['state_t']
    for key in ('torque_t', 'command_t'):
        times = run.arrays[key]
        times = times[(times >= seen[0]) & (times <= seen[-1])]
        known = np.isin(np.round(times * 1e9), np.round(seen * 1e9))
        assert times.size > 1000 and known.mean() > 0.99, (key, int((~known).sum()))
    assert run.arrays['torque_angle'].shape == run.arrays['torque'].shape
    assert 'loop latency (state -> application' in run.stdout


def test_report_from_the_bag_matches_the_demo_numbers(
        run: DemoRun, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    [swing] = run.summary['motions']
    begin, end = swing['bag_window_s']
    out = tmp_path / 'report'
    # `spine_analyze report BAG --window ...` as the demo prints it (the entry point itself).
    assert analyze.main(['report', str(run.bag), '--out', str(out), '--json', '--window',
                         f'{begin:.4f}', f'{end:.4f}']) == 0
    summary = json.loads(capsys.readouterr().out)
    assert json.loads((out / 'summary.json').read_text()) == summary
    assert (out / 'joint_positions.png').stat().st_size > 10_000
    ours, theirs = swing['tracking'], summary['tracking']
    assert theirs['samples'] == ours['samples'] > 400  # the same joint states
    # Same messages, same interpolation of the reference: equal up to float rounding.
    np.testing.assert_allclose(theirs['rms_error_deg'], ours['rms_error_deg'], rtol=1e-9)
    np.testing.assert_allclose(theirs['peak_error_deg'], ours['peak_error_deg'], rtol=1e-9)
    # The report's % refer to the largest |reference| in the window, the demo's to the
    # commanded amplitude; the sampled peak is within 1 ms of the crest.
    np.testing.assert_allclose(theirs['rms_error_percent'], ours['rms_error_percent'],
                               rtol=1e-3)
    # The report's peak currents are over the whole bag, which holds the whole motion.
    whole_run = np.array(list(summary['peak_current_command_a'].values()))
    assert np.all(whole_run >= np.array(swing['limits']['peak_command_a']) - 1e-12)


def test_report_splits_the_run_into_the_recorded_motions(run: DemoRun, tmp_path: Path) -> None:
    [swing] = run.summary['motions']
    data = load_run(run.bag)
    assert data.motion_commands.shape == (1, 4)
    np.testing.assert_allclose(data.motion_commands[0], swing['command'], rtol=0, atol=0)
    written = report.bag_report(data, load_spine_params(), default_torque_map(), tmp_path / 'r')
    [motion] = written.summary['motions']
    ours, theirs = swing['tracking'], motion['tracking']
    # The same start, window and samples as the demo found (window edges land on samples;
    # the edge tolerance keeps them inside in both time bases): equal up to float rounding.
    assert theirs['samples'] == ours['samples']
    np.testing.assert_allclose(theirs['rms_error_percent'], ours['rms_error_percent'],
                               rtol=1e-9)
    assert 'Per recorded motion_command' in report.format_bag_summary(written.summary)


def test_plotted_series_are_the_bag_data(
        run: DemoRun, mcap_messages: dict[str, list[tuple[int, Any]]], tmp_path: Path) -> None:
    """The whole-run figures (what run_demo.sh writes) against the mcap reader's messages."""
    params = load_spine_params()
    data = load_run(run.bag, progress=False)
    figures = report.bag_report(data, params, default_torque_map(), tmp_path / 'figs').figures
    states = [msg for _, msg in mcap_messages[STATES]]
    stamps = np.array([stamp_s(msg) for msg in states])
    times = stamps - stamps[0]
    positions = np.array([list(msg.position) for msg in states])
    references = [msg for _, msg in mcap_messages[REFERENCE]]
    ref_t = np.array([stamp_s(msg) for msg in references]) - stamps[0]
    ref_q = np.array([list(msg.position) for msg in references])
    covered = (times >= ref_t[0]) & (times <= ref_t[-1])
    for j in range(5):
        measured = find_line(figures['joint_positions'], f'measured_{j + 1}')
        np.testing.assert_allclose(measured.get_xdata(), times, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(measured.get_ydata(), np.degrees(positions[:, j]))
        expected = np.where(covered, np.interp(times, ref_t, ref_q[:, j]), np.nan)
        plotted = find_line(figures['joint_positions'], f'reference_{j + 1}').get_ydata()
        np.testing.assert_allclose(plotted, np.degrees(expected), rtol=0, atol=1e-9)
        error = find_line(figures['tracking_error'], f'error_{j + 1}').get_ydata()
        np.testing.assert_allclose(error, np.degrees(expected - positions[:, j]), rtol=0,
                                   atol=1e-9)
    currents = np.array([list(msg.data) for _, msg in mcap_messages[CURRENTS]])
    for coil in ('j1c1', 'j1c2'):
        line = find_line(figures['coil_currents_module1'], f'measured_{coil}')
        np.testing.assert_array_equal(line.get_ydata(), currents[:, COIL_LAYOUT.index(coil)])
