"""InstrumentLoggerModel reproduces the stored run of the code before its per-update fast paths.

tests/data/logger_model_reference.npz was written by tests/logger_reference.py at 0f4e03c: every packet
that reached the host and the buffer every 0.5 s, for both logger generations. A cheaper model must
publish the same (issue 23: outcomes must not change).
"""

import numpy as np
import pytest

import logger_reference as reference

REFERENCE = np.load(reference.REFERENCE)


@pytest.mark.parametrize("generation", reference.GENERATIONS)
def test_logger_model_reproduces_the_stored_reference_run(generation):
    run = reference.run(generation)
    stored = {k.split("/", 1)[1]: REFERENCE[k] for k in REFERENCE if k.startswith(generation + "/")}
    assert set(run) == set(stored)
    assert len(stored["arrived_seq"]) > 150  # the run delivered packets to compare
    for key, expected in stored.items():
        assert run[key].shape == expected.shape, key
        np.testing.assert_array_equal(np.isnan(run[key]), np.isnan(expected), err_msg=key)
        np.testing.assert_allclose(run[key], expected, rtol=0, atol=1e-12, err_msg=key)
