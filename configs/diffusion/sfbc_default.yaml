# SfBC: continuous-time VP with the linear schedule (any step count at sampling time).
schedule: linear
discrete_steps: null
prediction: noise
