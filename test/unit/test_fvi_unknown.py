"""Acceptance: FVI with ranging and refinement identifies rigs unlike T0 on the simulated rig.

Each plant of :data:`his_control.sim.fvi_unknown.PLANTS` (lightly and heavily damped, no zero,
resonances at 0.5 and 6 Hz, gains over a factor 25) and T0, with the default LVDT noise and
nothing told about the plant but the band: the identified frequency response within 2 % of
the true one over 0.1-10 Hz, the natural frequency within 0.5 %, and the truth within the
fit's own uncertainty of it (4 standard uncertainties). ``bench/bench_fvi_unknown.py`` prints
the same runs as a table, stepped and multisine.
"""
from __future__ import annotations

import pytest

from his_control.sim.fvi_unknown import PLANTS, identify, plant

ADAPTIVE = {'ranging.enabled': True, 'refine.enabled': True}
#: Acceptance: worst relative FRF error over 0.1-10 Hz, and of the natural frequency.
FRF_TOL = 0.02
WN_TOL = 0.005


@pytest.mark.parametrize('name', ['T0'] + [p.name for p in PLANTS])
def test_multisine_with_ranging_identifies_the_plant(name: str) -> None:
    out = identify(plant(name), {'excitation': 'multisine', **ADAPTIVE})
    assert out.fit is not None and out.resonance is not None, out.why
    print(f'{name}: FRF {100 * out.frf_error:.3f} %, w_n {100 * out.wn_error:+.4f} %, '
          f'zeta {100 * out.zeta_error:+.3f} %, rig {out.rig_s:.0f} s, {out.amplitudes}')
    assert out.frf_error < FRF_TOL
    assert abs(out.wn_error) < WN_TOL
    assert abs(out.wn_error) < 4 * out.resonance.wn_rel
    assert abs(out.zeta_error) < 4 * out.resonance.zeta_rel
    assert out.rig_s < 600.0
    # The moments were sized: the probe small, then at most max_amplitude_nm (50 N*m).
    assert max(out.amplitudes['probe']) <= 10.0
    assert 0.0 < max(a for k, v in out.amplitudes.items() for a in v) <= 50.0 + 1e-9


def test_stepped_with_ranging_identifies_a_stiff_6hz_rig() -> None:
    out = identify(plant('high_6hz'), {'excitation': 'stepped', 'count': 12, **ADAPTIVE})
    assert out.fit is not None and out.resonance is not None, out.why
    assert out.frf_error < FRF_TOL and abs(out.wn_error) < WN_TOL
    assert set(out.amplitudes['probe']) == {1.0}
    assert max(out.amplitudes['sweep']) == pytest.approx(50.0)   # capped where |G| is small
    assert min(out.amplitudes['sweep']) < 20.0                   # sized down at the resonance
