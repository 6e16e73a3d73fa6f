"""The graph across two hosts: two Linux network namespaces joined by a veth pair.

"spine" host: ``mcu_emulator`` + ``hw_bridge`` + ``current_allocator`` + ``joint_controller``;
"workstation": ``trajectory_generator`` + ``bag_recorder`` + the commanding client (an
in-process observer that publishes ``motion_command`` as ``ros2 topic pub`` does). DDS runs
over UDPv4 only (``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``: shared memory would bypass the veth,
/dev/shm is shared across network namespaces) with ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET``
and ``ROS_STATIC_PEERS`` = the other side's address (README, "Running on two machines").
The emulator runs in slow motion (``--time-scale``) so the shared 2-core host keeps up.

Shows: discovery across the link; the swing commanded from the workstation tracks within
the one-host bound; the workstation's bag holds every joint state its observer received;
a 2 s cut of the veth (``ip link set down``) during a motion: on the spine host the
controller reports the reference stale and holds its last position (its /diagnostics of
the cut reach the workstation once the link is back), the MCU keeps getting set-points and
its watchdog never trips; the workstation recorder reports the gap on /diagnostics, no
process exits, and the graph recovers on its own once the link is back; the bytes crossing
the link per second are printed.

Needs root and ``ip netns``: skipped with the reason otherwise.
"""

from __future__ import annotations

import ctypes
import json
import math
import os
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from spine_control.experiment.bag_check import recorder_argv
from spine_control.experiment.evaluation import analyse_motion
from spine_control.experiment.motions import Motion
from spine_control.experiment.observer import GraphRecorder
from spine_control.launch.config import GraphConfig
from spine_control.launch.graph import SpineGraph

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ros_harness import domain_id_for, pid_alive, poll_until

DOMAIN_ID = domain_id_for(__file__)
TAG = f'{os.getpid() % 100000}'
NS_SPINE, NS_WS = f'sp15s{TAG}', f'sp15w{TAG}'
VETH_SPINE, VETH_WS = f'v15s{TAG}', f'v15w{TAG}'
SPINE_IP, WS_IP = '10.215.0.1', '10.215.0.2'
RATE_HZ = 500
TIME_SCALE = 0.25
AMPLITUDE_RAD = math.radians(3.0)
SWING = Motion('swing', AMPLITUDE_RAD, 1.0, 0.0, 3.0)
ENDLESS_SWING = [AMPLITUDE_RAD, 1.0, 0.0, 0.0]
CUT_S = 2.0
TARGET_PERCENT = 5.0
REFERENCE_HOLD_S = 0.5
"""joint_controller holds a reference not refreshed for this long (steady clock), s."""
CONTROLLER = '/spine/joint_controller'
RECORDER = '/bag_recorder'
CLONE_NEWNET = 0x40000000


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(['ip', *args], capture_output=True, text=True, check=check,
                          timeout=10)


def _namespaces_usable() -> str:
    """'' when this process may create network namespaces, else why not."""
    if shutil.which('ip') is None:
        return 'no `ip` command (iproute2)'
    if os.geteuid() != 0:
        return 'network namespaces need root'
    probe = f'sp15probe{TAG}'
    result = _ip('netns', 'add', probe, check=False)
    if result.returncode != 0:
        return f'`ip netns add` refused: {result.stderr.strip()}'
    _ip('netns', 'del', probe, check=False)
    return ''


class Link:
    """The two namespaces and the veth between them (created here, deleted at exit)."""

    def __enter__(self) -> Link:
        try:
            _ip('netns', 'add', NS_SPINE)
            _ip('netns', 'add', NS_WS)
            _ip('link', 'add', VETH_SPINE, 'type', 'veth', 'peer', 'name', VETH_WS)
            for ns, dev, addr in ((NS_SPINE, VETH_SPINE, SPINE_IP), (NS_WS, VETH_WS, WS_IP)):
                _ip('link', 'set', dev, 'netns', ns)
                _ip('-n', ns, 'addr', 'add', f'{addr}/24', 'dev', dev)
                _ip('-n', ns, 'link', 'set', dev, 'up')
                _ip('-n', ns, 'link', 'set', 'lo', 'up')
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        for ns in (NS_SPINE, NS_WS):
            _ip('netns', 'del', ns, check=False)  # takes its veth end along
        _ip('link', 'del', VETH_SPINE, check=False)

    def set_up(self, up: bool) -> None:
        """The spine host's end of the veth up or down (down: both ends lose carrier)."""
        _ip('-n', NS_SPINE, 'link', 'set', VETH_SPINE, 'up' if up else 'down')

    def bytes(self) -> tuple[int, int]:
        """(tx, rx) bytes of the spine host's veth end so far."""
        out = _ip('-n', NS_SPINE, '-j', '-s', 'link', 'show', VETH_SPINE).stdout
        stats = json.loads(out)[0]['stats64']
        return int(stats['tx']['bytes']), int(stats['rx']['bytes'])


def host_env(peer_ip: str) -> dict[str, str]:
    """A host's DDS settings: SUBNET discovery, the peer's address, UDP only."""
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(DOMAIN_ID), ROS_AUTOMATIC_DISCOVERY_RANGE='SUBNET',
               ROS_STATIC_PEERS=f'{peer_ip};127.0.0.1', FASTDDS_BUILTIN_TRANSPORTS='UDPv4')
    return env


class NetnsGraph(SpineGraph):
    """A SpineGraph whose children run in network namespace ``ns``."""

    def __init__(self, config: GraphConfig, env: dict[str, str], ns: str) -> None:
        super().__init__(config, env=env)
        self.ns = ns

    def _in_ns(self, argv: list[str]) -> list[str]:
        return ['ip', 'netns', 'exec', self.ns, *argv]

    def node_argv(self, name: str) -> list[str]:
        return self._in_ns(super().node_argv(name))

    def emulator_argv(self, args: Sequence[str] | None = None) -> list[str]:
        return self._in_ns(super().emulator_argv(args))


def observer_in(ns: str, env: dict[str, str], node_name: str,
                topics: Sequence[str] | None = None) -> GraphRecorder:
    """A GraphRecorder whose DDS participant lives in network namespace ``ns``: built in a
    thread that entered ``ns`` (setns acts on the calling thread; the participant's sockets
    and threads are made there), spinning in a thread started from it."""
    libc = ctypes.CDLL('libc.so.6', use_errno=True)
    result: dict[str, Any] = {}

    def build() -> None:
        try:
            with open(f'/run/netns/{ns}') as handle:
                if libc.setns(handle.fileno(), CLONE_NEWNET) != 0:
                    raise OSError(ctypes.get_errno(), f'setns into {ns}')
            for key in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_STATIC_PEERS',
                        'FASTDDS_BUILTIN_TRANSPORTS'):
                os.environ[key] = env[key]
            recorder = GraphRecorder('/spine', DOMAIN_ID, node_name=node_name, topics=topics)
            recorder.start()
            result['recorder'] = recorder
        except BaseException as error:  # handed to the caller
            result['error'] = error

    thread = threading.Thread(target=build, name=f'observer_{ns}')
    thread.start()
    thread.join()
    if 'error' in result:
        raise result['error']
    return result['recorder']


def diagnostics_of(recorder: GraphRecorder, name: str,
                   since: float) -> list[tuple[float, int, str, dict[str, str]]]:
    """(arrival, level, message, values) of ``name``'s diagnostics after steady ``since``."""
    return [(arrival, level, message, values) for _, arrival, who, level, message, values
            in list(recorder.diagnostics) if who == name and arrival > since]


@pytest.fixture
def two_hosts(tmp_path: Path) -> Iterator[dict[str, Any]]:
    reason = _namespaces_usable()
    if reason:
        pytest.skip(f'two-host test: {reason}')
    saved = {key: os.environ.get(key) for key in
             ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_STATIC_PEERS', 'FASTDDS_BUILTIN_TRANSPORTS')}
    stats_file = tmp_path / 'mcu_stats.json'
    spine_env, ws_env = host_env(WS_IP), host_env(SPINE_IP)
    spine = NetnsGraph(GraphConfig(
        emulator=True, rate_hz=RATE_HZ, time_scale=TIME_SCALE, domain_id=DOMAIN_ID,
        log_dir=tmp_path / 'spine', nodes=('joint_controller', 'current_allocator', 'hw_bridge'),
        emulator_args=['--stats-file', str(stats_file)]), spine_env, NS_SPINE)
    ws = NetnsGraph(GraphConfig(
        domain_id=DOMAIN_ID, log_dir=tmp_path / 'ws', nodes=('trajectory_generator',),
        node_parameters={'trajectory_generator': {
            'use_sim_time': True, 'follow_joint_states': True,
            'publish_rate_hz': float(RATE_HZ)}}), ws_env, NS_WS)
    bag = tmp_path / 'bag'
    observers: list[GraphRecorder] = []
    with Link() as link:
        try:
            spine.start()
            ws.start()
            ws.group.start('bag_recorder', ws._in_ns(recorder_argv(bag, '/spine', True)))
            ws_obs = observer_in(NS_WS, ws_env, 'workstation_client')
            observers.append(ws_obs)
            yield {'link': link, 'spine': spine, 'ws': ws, 'ws_obs': ws_obs,
                   'bag': bag, 'stats_file': stats_file}
        finally:
            pids = [*spine.group.pids().values(), *ws.group.pids().values()]
            for observer in observers:
                observer.close()
            ws.stop()
            spine.stop()
            for key, value in saved.items():
                if value is None:
                    os.environ.pop(key, None)
                else:
                    os.environ[key] = value
            assert not [pid for pid in pids if pid_alive(pid)], 'children left running'


CHILD_FLAG = 'SPINE_TWO_HOSTS_CHILD'
"""Set in the fresh interpreter that runs the test body."""
IN_CHILD = os.environ.get(CHILD_FLAG) == '1'


@pytest.mark.skipif(IN_CHILD, reason='the fresh interpreter runs the body itself')
def test_two_hosts_in_a_fresh_interpreter() -> None:
    """Runs :func:`test_two_hosts_over_a_veth_survive_a_cut_link` in its own pytest process:
    the workstation's observer is an rclpy context in the test process, and after another
    test's contexts in the same process (LOCALHOST discovery) it discovered nothing across
    the veth (reproduced after test_cdr.py; alone it passes)."""
    reason = _namespaces_usable()
    if reason:
        pytest.skip(f'two-host test: {reason}')
    result = subprocess.run(
        [sys.executable, '-m', 'pytest', '-q', '-s', '-p', 'no:cacheprovider', __file__,
         '-k', 'test_two_hosts_over_a_veth_survive_a_cut_link'],
        env={**os.environ, CHILD_FLAG: '1'}, capture_output=True, text=True, timeout=900,
        cwd=Path(__file__).resolve().parent.parent)
    print(result.stdout[-6000:])
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-2000:]


@pytest.mark.skipif(not IN_CHILD, reason='run by test_two_hosts_in_a_fresh_interpreter')
def test_two_hosts_over_a_veth_survive_a_cut_link(two_hosts: dict[str, Any]) -> None:
    link: Link = two_hosts['link']
    spine: NetnsGraph = two_hosts['spine']
    ws: NetnsGraph = two_hosts['ws']
    ws_obs: GraphRecorder = two_hosts['ws_obs']
    def stats() -> dict[str, Any]:
        return json.loads(two_hosts['stats_file'].read_text())

    def check() -> None:
        spine.check()
        ws.check()

    def wait(predicate: Callable[[], Any], timeout_s: float, what: str) -> Any:
        return poll_until(predicate, timeout_s, what, check=check)

    # Discovery across the link: the workstation sees the spine's joint_states and clock,
    # the generator listens to the client, the loop closes on the spine host.
    wait(lambda: ws_obs.states > 50 and not math.isnan(ws_obs.sim_time_s), 90.0,
         'joint_states on the workstation (discovery across the veth)')
    wait(ws_obs.wait_for_subscribers, 60.0, 'trajectory_generator on motion_command')
    wait(lambda: diagnostics_of(ws_obs, RECORDER, 0.0) and int(
        diagnostics_of(ws_obs, RECORDER, 0.0)[-1][3].get('received /spine/joint_states', 0)),
         60.0, 'the workstation recorder receiving joint_states')
    # Settle: with 1 s here 3 of 11 swings tracked at 4.3-5.8 % instead of 0.8-1.5 % (cause
    # not found; with 3 s none in 7 runs).
    time.sleep(3.0)

    # The swing, commanded from the workstation, tracks as on one host.
    tx0, rx0 = link.bytes()
    t_bytes = time.monotonic()
    t_cmd = ws_obs.publish_motion(SWING.command)
    until = t_cmd + SWING.duration_s + 0.5
    wait(lambda: ws_obs.sim_time_s >= until, (SWING.duration_s + 0.5) / TIME_SCALE + 60.0,
         'the swing to finish')
    tx1, rx1 = link.bytes()
    wall = time.monotonic() - t_bytes
    result = analyse_motion(ws_obs.arrays(), SWING, t_cmd,
                            ws_obs.stale_reports(t_cmd, t_cmd + SWING.duration_s))
    rms = result.tracking.rms_error_percent
    print(f'two hosts, swing: RMS error % of amplitude {np.round(rms, 2)}; link spine->ws '
          f'{(tx1 - tx0) / wall / 1e3:.1f} kB/s, ws->spine {(rx1 - rx0) / wall / 1e3:.1f} '
          f'kB/s at {RATE_HZ * TIME_SCALE:g} joint_states/s of wall time')
    assert np.all(rms < TARGET_PERCENT), rms
    assert float(np.max(result.limits.peak_command_a)) <= 3.0

    # A 2 s cut during an endless swing.
    before = stats()
    ws_obs.publish_motion(ENDLESS_SWING)
    time.sleep(2.0)
    states_before_cut = ws_obs.states
    link.set_up(False)
    t_cut = time.monotonic()
    try:
        time.sleep(0.3)
        assert ws_obs.states - states_before_cut < 0.3 * RATE_HZ * TIME_SCALE + 5, \
            'joint_states still reach the workstation with the veth down (SHM?)'
        at_cut = stats()
        gap = wait(lambda: next((d for d in diagnostics_of(ws_obs, RECORDER, t_cut)
                                 if d[1] >= 1 and 'gap' in d[2]), None),
                   CUT_S, 'the workstation recorder reporting the gap')
        remaining = CUT_S - (time.monotonic() - t_cut)
        if remaining > 0:
            time.sleep(remaining)
        time.sleep(0.6)  # one stats-file period
        end_cut = stats()
    finally:
        link.set_up(True)
    t_up = time.monotonic()
    print(f'cut: recorder {gap[2]} after {gap[0] - t_cut:.2f} s; MCU set-points applied '
          f'during the cut {end_cut["setpoints_applied"] - at_cut["setpoints_applied"]}')
    # The loop on the spine host kept running (set-points applied, no watchdog trip).
    assert end_cut['setpoints_applied'] > at_cut['setpoints_applied']
    assert end_cut['watchdog_trips'] == at_cut['watchdog_trips']
    # Recovery without restarting anything.
    states_up = ws_obs.states
    # What the spine host did meanwhile reaches the workstation once the link is back
    # (reliable writers resend their history): the controller found the reference stale
    # and held its last position, i.e. stopped commanding motion.
    holding = wait(lambda: next((d for d in diagnostics_of(ws_obs, CONTROLLER, t_cut)
                                 if 'joint_reference stale' in d[2]), None), 60.0,
                   'joint_controller reporting the stale reference of the cut')
    print(f'spine host during the cut: {CONTROLLER}: {holding[2]}')
    wait(lambda: ws_obs.states > states_up + 50, 60.0, 'joint_states on the workstation again')
    wait(lambda: next((d for d in diagnostics_of(ws_obs, RECORDER, t_up)
                       if int(d[3].get('gaps /spine/joint_states', 0)) >= 1
                       and int(d[3].get('open_gaps', 1)) == 0), None), 60.0,
         'the recorder counting the closed gap')
    time.sleep(1.0)
    after = stats()
    print({key: int(after[key]) - int(before[key]) for key in after
           if isinstance(after[key], int)})
    assert int(after['watchdog_trips']) == int(before['watchdog_trips'])
    check()  # no process exited
    ws_obs.publish_motion([0.0, 1.0, 0.0, 0.0])
    observed = set(np.round(ws_obs.arrays()['state_t'], 6))

    # The bag on the workstation: every joint state the workstation received, gap reported.
    ws.group.stop('bag_recorder')
    from rosbags.highlevel import AnyReader

    stamps = []
    with AnyReader([two_hosts['bag']]) as reader:
        connections = [c for c in reader.connections if c.topic == '/spine/joint_states']
        for connection, _, raw in reader.messages(connections=connections):
            msg = reader.deserialize(raw, connection.msgtype)
            stamps.append(round(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9, 6))
        metadata = (two_hosts['bag'] / 'metadata.yaml').read_text()
    assert 'bag_recorder.gaps' in metadata and '/spine/joint_states' in metadata
    # (from the bag's first state: the observer may have matched the spine a moment before
    # the recorder did)
    missing = {t for t in observed if min(stamps) <= t <= max(stamps)} - set(stamps)
    assert not missing, f'{len(missing)} joint states the observer got are not in the bag'
    assert len(stamps) >= 0.9 * ws_obs.states
