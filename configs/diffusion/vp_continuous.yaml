# VP diffusion in continuous time (DPM-Solver style), linear schedule.
schedule: linear
discrete_steps: null
prediction: noise
