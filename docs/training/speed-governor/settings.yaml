# The Oracle, seeds 0-2, with the bow-beam speed governor (README, "Range beams and proximity shaping"):
# the randomised-standoff settings (five rays a beam, proximity to the stand-off regions) plus
# env.governor with its defaults (bow beams within +-20 deg; min speed 0.3 m/s at 2 m, 0.5 m/s more
# per metre beyond). 1,000 episodes in one stage, at 61a02b2, with
#   sgnav train --method oracle --seed S --preset quick --config settings.yaml --out DIR
# validation.jsonl: benchmarks/bench_policy_validation.py --method oracle --seeds 0,1,2 --episodes 60
# --protocol randomised --checkpoint-dir DIR --json FILE, with every episode's record (the same
# episodes as ../randomised-standoff/validation.jsonl).
episodes: 1000
env:
  layout: A
  tasks: [1, 2, 3]
  protocol: randomised
  sensor:
    rays_per_beam: 5
  reward:
    proximity_to_standoff: true
  governor:
    enabled: true
