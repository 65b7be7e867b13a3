# IDQL: continuous-time VP (any step count at sampling time).
schedule: linear
discrete_steps: null
prediction: noise
