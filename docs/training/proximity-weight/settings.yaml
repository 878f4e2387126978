# Oracle seeds 0-2, measured and not shipped (README, "Range beams and proximity shaping"): the settings of
# docs/training/randomised-standoff/ with a heavier proximity penalty, proximity_weight 0.5 and 1.0 (0.1
# there). Trained at 756dcdd with
#   sgnav train --method oracle --seed S --preset quick --config settings.yaml --out DIR
# (this file with the weight of the run), and scored by benchmarks/bench_policy_validation.py --method
# oracle --seeds 0,1,2 --episodes 60 --protocol randomised (weight-*-validation.jsonl, every episode's record).
episodes: 1000
env:
  layout: A
  tasks: [1, 2, 3]
  protocol: randomised
  sensor:
    rays_per_beam: 5
  reward:
    proximity_to_standoff: true
    proximity_weight: 1.0
