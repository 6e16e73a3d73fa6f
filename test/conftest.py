"""Suite-wide safety net: no process a test started outlives the test session.

Every child a test starts inherits ``SPINE_TEST_RUN`` (set here, once per pytest process);
after each test module any process still carrying this run's marker is killed and
reported, so one failing test cannot leave a graph running that slows down the rest.
"""

import contextlib
import os
import signal
import uuid
from pathlib import Path

import pytest

MARKER = 'SPINE_TEST_RUN'
os.environ.setdefault(MARKER, uuid.uuid4().hex)


def _marked_pids(marker: str) -> list[int]:
    needle = f'{MARKER}={marker}'.encode()
    pids = []
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            if needle in (entry / 'environ').read_bytes().split(b'\0'):
                pids.append(int(entry.name))
        except OSError:
            continue
    return pids


@pytest.fixture(scope='module', autouse=True)
def _no_process_left_behind(request):
    """After each test module (its own fixtures torn down first), kill what it left."""
    yield
    leftovers = _marked_pids(os.environ[MARKER])
    for pid in leftovers:
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)
    if leftovers:
        print(f'\n[conftest] {request.module.__name__} left {len(leftovers)} process(es) '
              f'running; killed: {leftovers}')
