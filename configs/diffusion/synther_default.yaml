# SynthER: continuous-time VP, noise prediction (any VP solver and step count at synthesis time).
# family: edm switches to SynthER's own EDM model (keys sigma_data, sigma_min, sigma_max, rho,
# p_mean, p_std; sample with solver=heun).
family: vp
schedule: linear
discrete_steps: null
prediction: noise
