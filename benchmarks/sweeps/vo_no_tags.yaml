# `no-tags` of `python benchmarks/frontend_bench.py --acceptance` as a sweep: visual odometry
# without tags (start from stillness), the default map-point policy against the previous one.
#
#   tagvio sweep benchmarks/sweeps/vo_no_tags.yaml --out sweeps/vo_no_tags --jobs 1
recordings:
  - scenario: no-tags
set:
  mode: vo
  frontend.threaded: false
settings:
  - {estimator.vo_marginalization: condition}
  - {estimator.vo_marginalization: marginalize, estimator.vo_pixel_sigma_px: 0.5}
