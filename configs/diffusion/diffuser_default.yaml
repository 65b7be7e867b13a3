# Diffuser: 20 discrete levels, cosine schedule, the network predicts the clean plan.
schedule: cosine
discrete_steps: 20
prediction: data
