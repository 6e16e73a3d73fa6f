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

from spine_control import analyze, demo, report
from spine_control.bag_data import load_run
from spine_control.core.actuator import default_torque_map
from spine_control.core.allocation import COIL_LAYOUT
from spine_control.core.params import load_spine_params
from spine_control.recording import read_metadata
from spine_control.report_plots import find_line

DOMAIN_ID = domain_id_for(__file__)
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
STATES = '/spine/joint_states'
REFERENCE = '/spine/joint_reference'
CURRENTS = '/spine/coil_currents'
MOTION = '/spine/motion_command'
STREAMS = [f'/spine/{name}' for name in demo.RECORDED_STREAMS]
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
    argv = [sys.executable, '-m', 'spine_control.demo', *DEMO_ARGS, '--domain-id',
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
    assert demo.main(argv) == 2  # before any graph is started
    error = capsys.readouterr().err
    assert f'{bag} exists already' in error and '--replace-bag' in error
    assert (bag / 'metadata.yaml').exists()


def test_only_a_bag_is_ever_replaced(tmp_path: Path) -> None:
    bag = tmp_path / 'old_bag'
    bag.mkdir()
    (bag / 'old_bag_0.mcap').write_bytes(b'')  # a killed recorder's bag: no metadata yet
    demo.prepare_bag_dir(bag, replace=True)
    assert not bag.exists()
    other = tmp_path / 'notes'
    other.mkdir()
    (other / 'keep.txt').write_text('mine')
    with pytest.raises(demo.BagDirectoryError, match='not a bag'):
        demo.prepare_bag_dir(other, replace=True)
    assert (other / 'keep.txt').read_text() == 'mine'
    fresh = tmp_path / 'deeper' / 'bag'
    demo.prepare_bag_dir(fresh, replace=False)
    assert fresh.parent.is_dir() and not fresh.exists()  # the recorder creates it


def test_recorder_command_line_records_the_namespace_with_sim_time() -> None:
    argv = demo.recorder_argv(Path('b'), '/spine', sim_time=True)
    assert argv[1:] == ['-m', 'spine_control.nodes.bag_recorder', '-o', 'b', '--use-sim-time']
    other = demo.recorder_argv(Path('b'), '/robot', sim_time=False)
    assert '/robot/motion_command' in other and '/diagnostics' in other
    assert '--use-sim-time' not in other


def test_demo_command_line_picks_the_graph(capsys: pytest.CaptureFixture) -> None:
    parser = demo.build_parser()
    default = demo.graph_config(parser.parse_args([]))
    assert default.mode == 'lockstep' and not default.emulator
    serial = demo.graph_config(parser.parse_args(['--emulator', '--rate-hz', '1000',
                                                  '--time-scale', '0.1']))
    assert serial.mode == 'paced' and serial.emulator and serial.plant_node == 'hw_bridge'
    assert serial.time_scale == 0.1 and serial.sim_time  # the nodes on the MCU's /clock
    with pytest.raises(SystemExit):
        demo.main(['--time-scale', '0.1'])  # slow motion is for the emulated MCU only
    assert 'only with --emulator' in capsys.readouterr().err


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
