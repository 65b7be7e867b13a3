# EDP: 1000 discrete levels, so the one-step approximation and DPM-Solver++ have room.
schedule: linear
discrete_steps: 1000
prediction: noise
