# The paper's claims checked against a results bundle: `python recipes/claims.py bundle=results/<name>`
# writes <bundle>/CLAIMS.md (verdict rule: mmddpg_rl/claims/rule.py, repeated in the file).
defaults:
  - claims_schema
  - _self_

bundle: null           # the results bundle directory (required)
output: null           # null: <bundle>/CLAIMS.md
bootstrap_reps: 20000  # seed-bootstrap replicates of every CI (their Monte Carlo error: CLAIMS.md)
bootstrap_seed: 0      # same seed, same CIs
confidence: 0.95

hydra:
  run:
    dir: outputs/claims/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
