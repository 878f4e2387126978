# Settings of an Oracle experiment trained and measured, not shipped (README, "Range beams and
# proximity shaping"): the five-ray, 6 m settings of docs/training/randomised-rays5 with the learning
# rate falling linearly from 3e-4 to zero over the 1,000 episodes. Trained at 71930c2 with
#   sgnav train --method oracle --seed S --preset quick --config settings.yaml --out DIR
episodes: 1000
ppo:
  learning_rate_schedule: linear
  learning_rate_end: 0.0
env:
  layout: A
  tasks: [1, 2, 3]
  protocol: randomised
  sensor:
    rays_per_beam: 5
  reward:
    proximity_margin_m: 6.0
