# The stand-in LES "diverges" (exits 3 without a result) when a yaw exceeds 15 deg in magnitude.
sleep: 1.5
fail_above: 15.0
