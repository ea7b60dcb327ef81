#!/usr/bin/env bash
# `make demo`: the paper in miniature on the embedded world, on a CPU.
#   synth -> stage 0 (MDM) -> samples -> stage 1 (CaKey; LoRA and CondMDI baselines) -> inbetweening sample
#   -> stage 2 (SceneCo) -> scene-aware sample with its metrics -> evaluator -> evaluate (report, with DNO)
# Each step is skipped when its result already exists, so an interrupted demo resumes where it stopped
# (`make clean-demo` starts over). WORLD and RUNS choose the folders; DEMO_SIZE=full|small the world.
# DEMO_PROFILE=full (`make demo-full`) trains Stages 0-1 about twice and Stage 2 1.8 times as long (half the
# scene samples keyframe-free in both, the Stage 2 recipe's keyframe_free_prob), adds the CaKey-dense,
# single-stage SceneCo, class-token SceneCo and keyframe-stride-80 ablations and the two triplet-trained baselines,
# and evaluates with more replications and DNO at 300 iterations (goal < 2 h on a 2-core CPU; its time and report: benchmarks/RESULTS.md, "`make demo-full`").
set -euo pipefail
WORLD=${WORLD:-data/world}
RUNS=${RUNS:-runs/demo}
SIZE=${DEMO_SIZE:-full}
PROFILE=${DEMO_PROFILE:-quick}
if [ "$PROFILE" = full ]; then
  # ablations get the steps of the row they are compared with (CaKey dense vs CaKey, single-stage vs SceneCo).
  # Stage 2 (all four models): 1,800 steps with half the scene samples keyframe-free (the recipe's), the
  # condition text + scene sampling runs under; chosen on the val split, where its scene guidance lowers CFR
  # at every w_s (benchmarks/RESULTS.md, "The text weight w_t"; the paper: always keyframes).
  S0_STEPS=2400; S1_STEPS=1200; LORA_STEPS=600; CONDMDI_STEPS=600; S2_STEPS=1800; EV_STEPS=600
  # the Stage 0 that demo-full's measured numbers come from (192-d, batch 32; its CaKey a quarter of that width):
  # the quick demo's 128-d, batch-16 Stage 0 (benchmarks/RESULTS.md, "Stage 0's size against steps at the
  # demo's budget") is not measured at this budget
  S0_ARGS="--model.init_args.backbone.latent_dim=192 --model.init_args.backbone.ff_size=384 --data.init_args.batch_size=32"
  S1_ARGS="--model.init_args.cakey.hidden=48"
  # DNO at the public code's lowest iteration count (300-800) with its 50 warm-up steps, 32 entries a replication
  DNO_ITERATIONS=300; DNO_REPLICATIONS=2
  EVAL_ARGS="--replications 3 --num-samples 64 --set dno.iterations=$DNO_ITERATIONS --set dno.warm_up=50 --set dno.replications=$DNO_REPLICATIONS"
else
  S0_STEPS=; S1_STEPS=; LORA_STEPS=; CONDMDI_STEPS=; S2_STEPS=; EV_STEPS=; S0_ARGS=; S1_ARGS=; EVAL_ARGS=
  DNO_ITERATIONS=50; DNO_REPLICATIONS=1  # the quick demo's DNO: recipes/eval/demo.yaml's dno section
fi
steps() { [ -n "$1" ] && echo "--trainer.max_steps=$1 --trainer.val_check_interval=$(( $1 / 4 ))"; true; }
export PYTHONUNBUFFERED=1
[ -t 1 ] || export TQDM_MININTERVAL=${TQDM_MININTERVAL:-15}  # progress bars every 15 s in logs
t0=$(date +%s)
say() { printf '\n==> [%4ds] %s\n' "$(( $(date +%s) - t0 ))" "$*"; }
fit() {  # fit RECIPE ROOT [overrides...]: train unless ROOT/checkpoints/last.ckpt exists
  local recipe=$1 root=$2; shift 2
  if [ -f "$root/checkpoints/last.ckpt" ]; then echo "(kept $root/checkpoints/last.ckpt)"; return; fi
  sceneadapt fit -c "$recipe" "$@" --trainer.default_root_dir="$root" --trainer.enable_progress_bar=false
}

# the machine and its fp32 GEMM rate now: the same 2-core CPU's speed moves within an hour, so a demo's time
# is read against it (benchmarks/RESULTS.md, "Machines" and "`make demo` wall time")
read -r WORLD_VERSION MACHINE < <(python -c 'from sceneadapt.datamodules.synthetic.world import WORLD_VERSION
from sceneadapt.precision import machine_line; print(WORLD_VERSION, machine_line())')
say "machine: $MACHINE"
say "1/8 embedded world ($SIZE) -> $WORLD"
# the marker names the generator's version: a world an older generator wrote is written again
MARK="$WORLD/.complete-$SIZE-v$WORLD_VERSION"
if [ ! -f "$MARK" ]; then
  sceneadapt synth "$WORLD" --seed 0 --size "$SIZE" --overwrite
  touch "$MARK"
else echo "(kept $WORLD)"; fi

say "2/8 stage 0: MDM on text-motion"
fit recipes/demo/stage0_t2m.yaml "$RUNS/stage0" --data.init_args.root="$WORLD/humanml3d" $(steps "$S0_STEPS") $S0_ARGS
S0="$RUNS/stage0/checkpoints/last.ckpt"

say "3/8 text-to-motion samples"
# sampled as the report samples (no guidance at the pure-noise step): the checkpoint carries its recipe's
# sampling, as the Stage 2 adapter file below does (recipes/eval/demo.yaml, docs/sampling.md)
sceneadapt generate --ckpt "$S0" --text "a person walks in a circle" --seconds 6 --num 2 --out "$RUNS/samples/stage0"

say "4/8 stage 1: CaKey inbetweening (and the MDM + LoRA and CondMDI baselines)"
fit recipes/demo/stage1_cakey.yaml "$RUNS/stage1_cakey" --model.init_args.base_ckpt="$S0" --data.init_args.root="$WORLD/humanml3d" $(steps "$S1_STEPS") $S1_ARGS
fit recipes/demo/stage1_lora.yaml "$RUNS/stage1_lora" --model.init_args.base_ckpt="$S0" --data.init_args.root="$WORLD/humanml3d" $(steps "$LORA_STEPS")
fit recipes/demo/stage1_condmdi.yaml "$RUNS/stage1_condmdi" --model.init_args.base_ckpt="$S0" --data.init_args.root="$WORLD/humanml3d" $(steps "$CONDMDI_STEPS")
A1="$RUNS/stage1_cakey/checkpoints/adapters-last.safetensors"
if [ "$PROFILE" = full ]; then
  fit recipes/demo/stage1_cakey.yaml "$RUNS/ablations/cakey_dense" -c recipes/ablations/cakey_dense.yaml \
    --model.init_args.base_ckpt="$S0" --data.init_args.root="$WORLD/humanml3d" $(steps "$S1_STEPS") $S1_ARGS
fi
say "    an inbetweening sample: keyframes every second of a held-out clip"
KEYCLIP=$(head -n 1 "$WORLD/humanml3d/test.txt")
sceneadapt generate --ckpt "$S0" --adapters "$A1" --keyframes "$WORLD/humanml3d/new_joints/$KEYCLIP.npy" \
  --key-stride 20 --seconds 5 --num 1 --keyframe-warp root --out "$RUNS/samples/stage1"

say "5/8 stage 2: SceneCo + voxel ViT with prior preservation"
fit recipes/demo/stage2_sceneco.yaml "$RUNS/stage2_sceneco" --model.init_args.base_ckpt="$S0" \
  --model.init_args.adapters="$A1" --data.init_args.root="$WORLD" $(steps "$S2_STEPS")
if [ "$PROFILE" = full ]; then
  say "    Table 1's feed-forward baselines: MDM + ControlNet and MDM + SceneCo on the world's text-scene-motion triplets"
  fit recipes/demo/baseline_controlnet.yaml "$RUNS/baseline_controlnet" --model.init_args.base_ckpt="$S0" \
    --data.init_args.root="$WORLD" $(steps "$S2_STEPS")
  fit recipes/demo/baseline_sceneco_triplets.yaml "$RUNS/baseline_sceneco_triplets" --model.init_args.base_ckpt="$S0" \
    --data.init_args.root="$WORLD" $(steps "$S2_STEPS")
  fit recipes/demo/stage2_sceneco.yaml "$RUNS/ablations/sceneco_single_stage" -c recipes/ablations/sceneco_single_stage.yaml \
    --model.init_args.base_ckpt="$S0" --data.init_args.root="$WORLD" $(steps "$S2_STEPS")
  fit recipes/demo/stage2_sceneco.yaml "$RUNS/ablations/sceneco_stride80" -c recipes/ablations/sceneco_stride80.yaml \
    --model.init_args.base_ckpt="$S0" --model.init_args.adapters="$A1" --data.init_args.root="$WORLD" $(steps "$S2_STEPS")
  fit recipes/demo/stage2_sceneco.yaml "$RUNS/ablations/sceneco_class_token" -c recipes/ablations/sceneco_class_token.yaml \
    --model.init_args.base_ckpt="$S0" --model.init_args.adapters="$A1" --data.init_args.root="$WORLD" $(steps "$S2_STEPS")
fi
A2="$RUNS/stage2_sceneco/checkpoints/adapters-last.safetensors"

say "6/8 a scene-aware sample in a room, with its collision metrics"
# the start pose of the evaluation set's first entry (clear of furniture, Supplementary §6)
EVALSET="$RUNS/report/evalset.json"
[ -f "$EVALSET" ] || sceneadapt evalset --world "$WORLD" --out "$EVALSET" --num 256 --seed 0 --split test
read -r ROOM START < <(python -c "import json,sys; e=json.load(open(sys.argv[1]))['entries'][0]; print(e['scene'], f\"{e['x']},{e['z']},{e['heading']}\")" "$EVALSET")
sceneadapt generate --ckpt "$S0" --adapters "$A2" --text "a person runs forward" --scene "$WORLD/trumans/Scene/$ROOM.npy" \
  --start="$START" --ws 1.0 --wt 2.5 --seconds 6 --num 2 --out "$RUNS/samples/stage2"

say "7/8 text-motion evaluator (contrastive, for FID / R-precision)"
fit recipes/demo/evaluator.yaml "$RUNS/evaluator" --data.init_args.root="$WORLD/humanml3d" $(steps "$EV_STEPS")

say "8/8 evaluation: the paper's tables in miniature"
say "    DNO (Table 1's optimisation baseline): $DNO_ITERATIONS iterations of 10 DDIM steps on 32 entries x $DNO_REPLICATIONS replication(s)"
# the evaluation recipe names the default folders; point it at this run's
mkdir -p "$RUNS"
sed -e "s#data/world#$WORLD#g" -e "s#runs/demo#$RUNS#g" -e "s#runs/ablations#$RUNS/ablations#g" recipes/eval/demo.yaml > "$RUNS/eval_recipe.yaml"
sceneadapt evaluate -c "$RUNS/eval_recipe.yaml" --out "$RUNS/report" $EVAL_ARGS

say "done in $(( $(date +%s) - t0 )) s; report: $RUNS/report/report.md"
say "machine now: $(python -c 'from sceneadapt.precision import machine_line; print(machine_line())')"
