"""The committed bags of the bilinear configs, replayed offline: every parameter to 1e-6 with
the exact basis, and ``--compare-springs`` reports the bilinear type."""
import json
import subprocess

import pytest

from test_bags_committed import BAGS, CONFIG, PWL_IDENTIFY

TRUTH = {'one_sided_stop': {'x.m': 2.0, 'f.c': 10.0, 'f.k1': 2e4, 'f.k2': 2e5, 'f.xs': 5e-4},
         'cracked_beam': {'x.m': 2.0, 'f.c': 10.0, 'f.k1': 2e4, 'f.k2': 3e4, 'f.xs': 0.0}}


@pytest.mark.parametrize('bag', sorted(TRUTH))
def test_bilinear_bag_identified_and_compared(bag):
    out = subprocess.run([*PWL_IDENTIFY, str(BAGS / f'{bag}.mcap'), '--params',
                          str(CONFIG / f'{bag}.yaml'), '--json', '--start', '2000', '--count',
                          '1000', '--compare-springs'], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    (w,) = doc['windows']
    assert w['trusted'], w['verdict']
    for k, v in TRUTH[bag].items():
        assert abs(w['parameters'][k] - v) <= 1e-6 * (abs(v) if v else 1e-3), k
    (choice,) = doc['spring_choice']
    c = choice['links']['f']
    assert c['chosen'] == 'bilinear' and c['strength'] == 'very strong'
    assert c['candidates'][0]['kind'] == 'bilinear'
