# The `tiny` preset of `dipe demo` / `dipe ablate` (`--preset tiny`): the demo's set-up (demo.yaml) scaled
# to the tiny synthetic benchmark (4 training samples at 128x64, trained at 64x64), for quick checks of the
# whole pipeline; its numbers mean nothing.
base: demo.yaml
name: demo_tiny
data:
  batch_size: 2
  val_batch_size: 2
  num_workers: 0
  val_max_samples: 2
trainer:
  max_steps: 10  # the tiny recipe: enough to run every stage (2 steps an epoch), not to learn anything
log:
  histogram_samples: 2
