# The toy experiment of Sec. 5.1 (Fig. 1): gradient ascent on phi for
# Q~(a) = -||a - 1||^2 + 50, a = phi + sigma X, X ~ N(0, I_2). Optimum phi = (1, 1).
# Run: python sota_scripts/toy.py [key=value ...]
defaults:
  - _self_
  - override hydra/job_logging: stdout

sigma: 5.0
phi0: [-4.0, 6.0]        # start of every path (far from the optimum, inside the plotted box)
steps: 100               # gradient-ascent iterations
lr: 0.05                 # phi <- phi + lr * G; the exact flow contracts by (1 - 2 lr) per step
seeds: [0, 1, 2, 3]      # one path per seed and estimator
rmse_replicates: 8       # estimates drawn at each iterate (the first one is the step); RMSE is exact
                         # because the true gradient -2 (phi - 1) is known
threads: 1
out_dir: outputs/toy     # CSVs and PNGs are written here
plot: true
plot_seed: 0             # the seed whose paths are drawn on the contour map

# Each estimator is a SobolNormalSampler configuration (torchrl_atq.sampler). num_points is only for
# "mc" with a size that is not a power of two (the paper's MC-50), which the library's "mc" cannot
# express: those points are iid normals with equal weights.
estimators:
  SAC (MC-1):
    estimator: sac
  MC-50:
    estimator: mc
    num_points: 50
  ATQ G(4), M=6:
    estimator: atq
    max_level: 6
    base_level: 4
    scramble: owen
  QMC-64:
    estimator: qmc
    max_level: 7
    base_level: 6
    scramble: owen
  QMC-32:                # plain QMC below ATQ's mean evaluated cost (40), for an equal-cost view
    estimator: qmc
    max_level: 6
    base_level: 5
    scramble: owen
  two-level MC G^MC(4), M=6:
    estimator: atq_mc
    max_level: 6
    base_level: 4

hydra:
  run:
    dir: ${out_dir}
  output_subdir: null
  job:
    chdir: false
