# SynthER: continuous-time VP, noise prediction (any VP solver and step count at synthesis time).
schedule: linear
discrete_steps: null
prediction: noise
