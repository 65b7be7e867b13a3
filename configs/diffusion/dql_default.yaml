# DQL: a 5-level discrete VP model with the linear schedule (the paper's DDPM, 5 steps).
schedule: linear
discrete_steps: 5
prediction: noise
