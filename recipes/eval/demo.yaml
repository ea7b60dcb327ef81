# `sceneadapt evaluate -c recipes/eval/demo.yaml`: the paper's Tables 1 and 3 in miniature on the
# embedded world, from the models `make demo` trains (runs/demo/...). Report: runs/demo/report/.
# Sized for a 2-core CPU: every row x 32 entries x 4 replications (DNO: the first), 10 DPM-Solver++(2M) steps at the
# karras spacing (the demo models' schedule has 50): the same calls as 10 DDIM steps, and on the demo
# models equal to the paper's 50 DDIM steps on every measured row, where 10 evenly spaced steps are not
# (benchmarks/RESULTS.md, "Sampler and timestep spacing"; its time: "`make demo` wall time"). bf16 pays
# only on CPUs with AMX/AVX512-BF16, which `precision: auto` detects. Tighter intervals:
# `--replications N --num-samples N`.
data:
  world: data/world                 # holds humanml3d/ and trumans/ (sceneadapt synth data/world --size full)
evalset:
  path: runs/demo/report/evalset.json   # built here (sceneadapt evalset) when missing
  num: 256
  seed: 0
  split: test
evaluator: runs/demo/evaluator/checkpoints/last.ckpt   # sceneadapt fit -c recipes/demo/evaluator.yaml
stage0: runs/demo/stage0/checkpoints/last.ckpt
sampling:
  sampler: dpm++2m                  # ddim | ddpm | dpm++2m
  steps: 10
  spacing: karras                   # uniform (MDM's) | quadratic | logsnr | karras
  w_t: 2.5
  # no guidance at the first, pure-noise step (t = 49, σ ≈ 1015), as the demo's Stage 0 recipe samples; every
  # other step is guided. Chosen on the val split (benchmarks/RESULTS.md, "No guidance at the pure-noise
  # step"; docs/sampling.md)
  guidance_interval: [0.0, 100.0]
  # Every keyframed row (imputation, LoRA, CaKey, Table 4) is warped through its keyframes' root at each
  # step (docs/sampling.md "Keyframe motion warping"; the paper: none). Root only, because the keyframe
  # error is the sampler's drift of the global root while the pose lands (benchmarks/RESULTS.md, "CaKey's
  # keyframe error along a sampling run" and "Keyframe warping").
  keyframe_warp: root               # none | root | all
  batch_size: 64
  precision: auto                   # auto | fp32 | bf16
w_s: [0.0, 0.3, 0.5, 1.0, 2.0]
protocol:
  # 4, not 2: an interval from two values is itself a guess, and a 2 x 32 draw can miss a larger run's
  # mean by more than its interval (benchmarks/RESULTS.md, "Evaluation protocol size")
  replications: 4
  num_samples: 32                   # >= 32: R-precision batches of exactly 32
  seed: 0
  diversity_pairs: 300              # capped at num_samples - 1
scene:
  sceneadapt: runs/demo/stage2_sceneco/checkpoints/adapters-last.safetensors
  scene_term: true                  # also D(∅,∅), D(∅,S), D(∅,S′) (another room's grid), no text (docs/sampling.md)
  extra:
    - name: SceneCo single-stage (w/o Stage 1)
      adapters: runs/ablations/sceneco_single_stage/checkpoints/adapters-last.safetensors
      w_s: [0.5]
      optional: true
    - name: SceneCo keyframe stride 80    # Fig. "keyframe strides": the adapter file's training record says 80 > 40
      adapters: runs/ablations/sceneco_stride80/checkpoints/adapters-last.safetensors
      w_s: [1.0]
      optional: true
    - name: SceneCo class token (Table 5)  # the adapter file's sceneco config says scene_tokens: class
      adapters: runs/ablations/sceneco_class_token/checkpoints/adapters-last.safetensors
      w_s: [1.0]
      optional: true
    # Table 1's feed-forward baselines trained on the world's text-scene-motion triplets (docs/data.md,
    # "Text–scene–motion triplets"); sampled with text guidance over text + scene, so no w_s
    - name: MDM + ControlNet (triplets)   # sceneadapt fit -c recipes/demo/baseline_controlnet.yaml
      adapters: runs/demo/baseline_controlnet/checkpoints/adapters-last.safetensors
      role: triplet_controlnet
      optional: true
    - name: MDM + SceneCo (triplets)      # sceneadapt fit -c recipes/demo/baseline_sceneco_triplets.yaml
      adapters: runs/demo/baseline_sceneco_triplets/checkpoints/adapters-last.safetensors
      role: triplet_sceneco
      optional: true
inbetween:
  keyframe_stride: 20
  imputation: true
  lora: runs/demo/stage1_lora/checkpoints/adapters-last.safetensors
  cakey: runs/demo/stage1_cakey/checkpoints/adapters-last.safetensors
  condmdi:                          # Table 3's CondMDI: the whole MDM fine-tuned with keyframe input channels
    path: runs/demo/stage1_condmdi/checkpoints/last.ckpt
    optional: true                  # absent (not trained): the row is left out with a note
  extra:
    - name: CaKey w/o sparse modulation
      adapters: runs/ablations/cakey_dense/checkpoints/adapters-last.safetensors
      optional: true
probes:                             # does the model read the room? (eval/probes.py; report section "Probes")
  enabled: true
  num: 32
  w_s: 1.0
dno:                                # Table 1's optimisation baseline: noise optimisation on Stage 0 (eval/dno.py)
  enabled: true
  num_samples: 32                   # entries per replication (a seeded subset; R-precision's batch at least)
  replications: 1                   # each entry costs ~150 plain samples at 50 iterations: the first replication only
  iterations: 50                    # the quick demo's budget, not the public code's 300-800 (the row's name says which;
  warm_up: 5                        # `make demo-full` runs 300 with its 50 warm-up steps)
  ddim_steps: 10
  margin: 0.0
scene_inbetween:                    # Table 4: Stage 1 vs Stage 2 on TRUMANS test clips, no text
  keyframe_stride: 40               # Stage 2's (recipes/demo/stage2_sceneco.yaml)
  clip_stride: 60                   # overlapping 120-frame clips: about twice as many test clips
  split: test
  w_s: 1.0
out: runs/demo/report
save_joints: true                 # world joints per sample (~25 MB), for `sceneadapt view runs/demo/report`
