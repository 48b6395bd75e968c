# The paper's identified open loop (eq. 6): roll-actuator moment -> roll angle.
# Interpretation (DESIGN.md section 1): angle in degrees per moment in kN*m, which gives a bench
# rig of about 5.4 kg*m^2 roll inertia and 950 N*m/rad roll stiffness. Topics carry SI units;
# the loader converts (rad per N*m).
description: Paper T0, identified open loop by FVI (eq. 6)
num: [-97.64, 10630.0]
den: [1.0, 1.547, 176.7]
input_unit: kN*m
output_unit: deg
