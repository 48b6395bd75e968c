"""The paper's published figures, in one place, for comparison tables and plots only.

Nothing here feeds a computation of this project's results; every report prints these
beside the numbers it computed. Units: transfer functions in deg per kN·m (DESIGN.md 1).
"""
from __future__ import annotations

from his_control.core.lti import TransferFunction

#: eq. 6, identified open loop (roll-actuator moment -> roll angle)
T0 = TransferFunction.from_coefficients([-97.64, 10630.0], [1.0, 1.547, 176.7])
#: eq. 11, identified closed loop with the moderate LQG
T_MODERATE = TransferFunction.from_coefficients(
    [-472000.0, 8555.0], [1.0, 55.65, 540.9, 11140.0, 43880.0])
#: eq. 12, identified closed loop with the aggressive LQG
T_AGGRESSIVE = TransferFunction.from_coefficients(
    [2530000.0, -189900.0], [1.0, 148.6, 9387.0, 49050.0, 1586000.0])
#: eq. 8 and 10
GAINS = {'moderate': (11.29, 26.17, 31.95, 316.22),
         'aggressive': (23.72, 91.81, 191.43, 3162.27)}
#: section 5: drop test maximum roll (deg) and stabilisation time (s)
DROP_PEAK_DEG = {'passive': 4.56, 'moderate': 3.0, 'aggressive': 2.05}
SETTLING_S = {'passive': 5.0, 'active': 4.0}
#: section 4.2: the resonance is "approximately 2.3 Hz"; peaks lower by 21.9 % / 10.1 %
RESONANCE_HZ = 2.3
PEAK_REDUCTION_DB_PERCENT = {'aggressive': 21.9, 'moderate': 10.1}
#: section 5.2: maximum circuit pressure, active vs passive
PRESSURE_INCREASE_PERCENT = 42.9
