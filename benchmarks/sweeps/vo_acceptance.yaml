# The accuracy loop of `python benchmarks/frontend_bench.py --acceptance` as a sweep: each scenario
# with tags only, tags + map points (the default `condition` policy, 0.25 px) and the previous
# default (`marginalize`, 0.5 px). The bench's "tags only for the first 20 s" cases cut the tags
# inside the script (no run-configuration key) and stay there; `no-tags` is vo_no_tags.yaml.
#
#   tagvio sweep benchmarks/sweeps/vo_acceptance.yaml --out sweeps/vo_acceptance --jobs 1
#
# --jobs 1 on 2 cores: a tags+vo run has a matching process of its own (docs/sweep.md).
recordings:
  - scenario: default          # 30 s, rendered (a setting is tags+vo)
  - scenario: tags-sparse      # 40 s
set:
  frontend.threaded: false     # as the bench runs (the frame order does not depend on timing)
settings:
  - {mode: tags}
  - {mode: tags+vo}
  - {mode: tags+vo, estimator.vo_marginalization: marginalize, estimator.vo_pixel_sigma_px: 0.5}
