"""completeness.check against hand-built accounts: what the plant said against the tags recorded."""
import numpy as np

from smartbeam_ros import completeness, topics

LOCKSTEP_STREAMS = list(topics.PLANT_STREAMS) + [topics.ACTUATOR, topics.DIAGNOSTICS, topics.DISTURBANCE]


def streams(n, drop=None):
    k = np.arange(n)
    out = {t: k for t in LOCKSTEP_STREAMS}
    if drop is not None:
        topic, sample = drop
        out[topic] = k[k != sample]
    return out


def test_every_sample_of_a_completed_run_is_complete():
    status = {'state': 'done', 'run': 'r1', 'steps': 50, 'n_steps': 50}
    assert completeness.check(status, streams(50), 'lockstep', 'r1') == (True, [])


def test_a_lost_sample_is_named():
    status = {'state': 'done', 'run': 'r1', 'steps': 50, 'n_steps': 50}
    complete, problems = completeness.check(status, streams(50, (topics.ACTUATOR, 17)), 'lockstep', 'r1')
    assert complete is False and problems == [f'{topics.ACTUATOR}: 1 of 50 samples missing (first: k = 17)']


def test_no_plant_account_is_unknown_but_a_truncated_recording_without_one_is_incomplete():
    # a replay or a foreign recording: nothing to check against
    complete, problems = completeness.check(None, streams(10), 'lockstep')
    assert complete is None and len(problems) == 1
    # the recorder killed before the plant's status reached the bag (seen under load in CI)
    complete, problems = completeness.check(None, streams(10), 'lockstep', truncated=True)
    assert complete is False
    assert problems == ['the recording was not closed (truncated: the recorder crashed or was killed)',
                        'no plant status recorded before the recording was cut off']
