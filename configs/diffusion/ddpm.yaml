# VP diffusion trained on 100 discrete levels (DDPM), noise prediction, cosine schedule (as in
# Diffusion Policy). Any VP solver samples the trained model (dmzoo eval solver=... steps=...).
schedule: cosine
discrete_steps: 100
prediction: noise
