"""The wire-protocol test vectors (test/data/wire_vectors.json) and the hypothesis settings
and strategies shared by the test_protocol*.py files."""

import json
from pathlib import Path

from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

ROOT = Path(__file__).resolve().parent.parent
VECTORS_PATH = ROOT / 'test' / 'data' / 'wire_vectors.json'
VECTORS = json.loads(VECTORS_PATH.read_text())['vectors']
FAST = settings(max_examples=150, deadline=None,
                suppress_health_check=[HealthCheck.too_slow])
u16 = st.integers(0, 0xFFFF)


def unhex(text: str) -> bytes:
    """The bytes of a hex dump as the vectors and the document write them (spaces allowed)."""
    return bytes.fromhex(''.join(text.split()))


def floats(lo, hi):
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)
