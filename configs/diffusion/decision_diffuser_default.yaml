# Decision Diffuser: 20 discrete levels, cosine schedule, the network predicts the noise.
schedule: cosine
discrete_steps: 20
prediction: noise
