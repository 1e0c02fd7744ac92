# The `full` preset of `dipe demo` / `dipe ablate` (`--preset full`): the demo's set-up (demo.yaml) on the
# full synthetic benchmark (640x192 frames, trained at 320x96), with the larger batch and loader a GPU
# wants; the precision follows the device (bf16-mixed where it is native, dipe.training.device).
base: demo.yaml
name: demo_full
data:
  batch_size: 16
  val_batch_size: 16
  num_workers: 4
  val_max_samples: 64
trainer:
  # The full recipe (a GPU run). PLACEHOLDER, like demo.yaml's: the number is chosen by measurement (issue #20).
  max_steps: 20000
