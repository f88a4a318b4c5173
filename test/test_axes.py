import math

import pytest

from smartbeam_ros.axes import axis_values, grid, random_points
from smartbeam_ros.params import ConfigError


def test_a_list_axis_is_its_values_and_a_range_is_linear_or_geometric():
    assert axis_values('a', [1.0, 2.0]) == [1.0, 2.0]
    assert axis_values('a', {'from': 0.0, 'to': 1.0, 'num': 5}) == [0.0, 0.25, 0.5, 0.75, 1.0]
    log = axis_values('a', {'from': 0.1, 'to': 10.0, 'num': 3, 'scale': 'log'})
    assert [round(v, 12) for v in log] == [0.1, 1.0, 10.0]
    assert axis_values('n', {'from': 1, 'to': 3, 'num': 3}) == [1, 2, 3]
    assert axis_values('a', {'from': 2.0, 'to': 5.0, 'num': 1}) == [2.0]


def test_the_grid_is_the_product_with_the_last_axis_fastest():
    points = grid({'a': [1, 2], 'b': ['x', 'y', 'z']})
    assert points == [{'a': 1, 'b': 'x'}, {'a': 1, 'b': 'y'}, {'a': 1, 'b': 'z'},
                      {'a': 2, 'b': 'x'}, {'a': 2, 'b': 'y'}, {'a': 2, 'b': 'z'}]


def test_random_points_stay_in_range_and_repeat_with_the_seed():
    axes = {'u': {'from': 0.1, 'to': 2.0, 'num': 10, 'scale': 'log'}, 'c': ['pd', 'psmc_aac']}
    a, b = random_points(axes, 50, seed=3), random_points(axes, 50, seed=3)
    assert a == b and len(a) == 50
    assert all(0.1 <= p['u'] <= 2.0 and p['c'] in ('pd', 'psmc_aac') for p in a)
    # log-uniform: about half the draws fall below the geometric mean
    below = sum(p['u'] < math.sqrt(0.2) for p in random_points(axes, 2000, seed=1))
    assert 900 < below < 1100


@pytest.mark.parametrize('spec, word', [([], 'empty'), ({'from': 0, 'to': 1}, 'num'),
                                        ({'from': 0, 'to': 1, 'num': 0}, 'num'),
                                        ({'from': 0, 'to': 1, 'num': 2, 'scale': 'db'}, 'scale'),
                                        ({'from': 0, 'to': 1, 'num': 2, 'scale': 'log'}, 'log'),
                                        ({'from': 'a', 'to': 1, 'num': 2}, 'from'),
                                        ({'from': 0, 'to': 1, 'num': 2, 'step': 1}, 'step'),
                                        (3.0, 'list')])
def test_bad_axes_name_the_axis_and_what_is_allowed(spec, word):
    with pytest.raises(ConfigError) as err:
        axis_values('psmc.u', spec)
    assert 'psmc.u' in str(err.value) and word in str(err.value)
