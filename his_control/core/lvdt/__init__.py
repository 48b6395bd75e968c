"""The LVDTs in the pure core: geometry, calibration, driver parameters, checks, diagnostics.

:mod:`.geometry` turns roll into the two sensors' displacements and back,
:mod:`.calibration` volts into metres, :mod:`.params` configures one driver (node
``lvdt_driver``), :mod:`.checks` decides which readings may be published and
:mod:`.diagnostics` reports on it. The device readers are in :mod:`his_control.io`, the
simulated sensor in :mod:`his_control.sim.lvdt_sensor`.
"""
