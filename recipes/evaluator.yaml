# Contrastive text–motion evaluator (sceneadapt.metrics.evaluator.ContrastiveEvaluator) for data
# without released evaluator weights; with HumanML3D itself, the released T2M evaluator gives
# paper-comparable numbers (recipes/eval/paper.yaml, evaluator.kind: t2m).
# Evaluators read RELATIVE features normalised with the dataset's Mean/Std (abs_root: false,
# docs/facts.md §8.2); `sceneadapt evaluate` converts generated global-root motion to that form
# and takes the statistics from this run's checkpoint (the DataModule state Lightning stores).
#   sceneadapt fit -c recipes/evaluator.yaml --data.init_args.root=/path/to/HumanML3D
seed_everything: 20
model:
  class_path: sceneadapt.metrics.evaluator.ContrastiveEvaluator
  init_args:
    text_encoder: ${data.init_args.text_encoder}
    width: 512
    layers: 4
    heads: 8
    embed_dim: 512
    dropout: 0.1
    downsample: 4        # the T2M evaluator's unit length
    temperature: 0.07
    lr: 1.0e-4
    weight_decay: 0.01
data:
  class_path: sceneadapt.datamodules.HumanML3DDataModule
  init_args:
    # root: /path/to/HumanML3D   (required: pass --data.init_args.root=...)
    batch_size: 128
    num_workers: 8
    abs_root: false      # evaluators take relative features
    text_encoder: minilm # the same encoder the stages use
trainer:
  max_steps: 100000
  val_check_interval: 2000
  check_val_every_n_epoch: null
  limit_val_batches: 20
  log_every_n_steps: 100
  gradient_clip_val: 1.0
  default_root_dir: runs/evaluator
