"""The atheris harness's check runs here on random inputs, so it stays in step with the framers."""

import numpy as np
import pytest

from fuzz.fuzz_framers import FRAMERS, check_one


@pytest.mark.parametrize("name", sorted(FRAMERS))
def test_harness_check_holds_on_random_and_mixed_bytes(name):
    import importlib

    module, cls = FRAMERS[name]
    framer_cls = getattr(importlib.import_module(module), cls)
    rng = np.random.default_rng(1)
    samples = [b"", rng.integers(0, 256, 5000, dtype=np.uint8).tobytes(),
               (b"\x75\x65\xcc\xc4$PIXSE,ATITUD,1.0,2.0*00\r\nIX\x03\xa5\x10" * 50)]
    for data in samples:
        check_one(framer_cls, data, rng.integers(0, 1 << 16, 6).tolist())
