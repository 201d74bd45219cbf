"""Behaviour pinned: every controller on every scenario (and the plant, delay, servo, disturbance and
discretisation variants of test/golden.py) gives the recorded closed-loop timeseries to 1e-9."""
import numpy as np
import pytest

import golden

RECORDED = np.load(golden.DATA)


@pytest.mark.parametrize("case", golden.CASES, ids=golden.case_key)
def test_closed_loop_equals_the_recorded_timeseries(case):
    states, inputs = golden.run_case(case)
    key = golden.case_key(case)
    want_x, want_u = RECORDED[key + "|states"], RECORDED[key + "|inputs"]
    assert states.shape == want_x.shape and inputs.shape == want_u.shape, key
    np.testing.assert_allclose(states, want_x, rtol=0, atol=1e-9, err_msg=key)
    np.testing.assert_allclose(inputs, want_u, rtol=0, atol=1e-9, err_msg=key)


def test_the_recording_covers_every_case_and_moves():
    """A recording of standstill would pin nothing: every case drives (the vehicle moves metres)."""
    assert sorted(RECORDED.files) == sorted(golden.case_key(c) + s for c in golden.CASES for s in ("|states", "|inputs"))
    for case in golden.CASES:
        x = RECORDED[golden.case_key(case) + "|states"]
        assert np.hypot(*(x[-1, 4:6] - x[0, 4:6])) > 10.0, golden.case_key(case)
