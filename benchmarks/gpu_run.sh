#!/usr/bin/env bash
# The GPU runs recorded in benchmarks/RESULTS.md, in one go (about 5-8 minutes on an H100).
# Run from the project root on a CUDA host with warp-lang importable (pytest optional);
# results go to ${OUT:-out}/. Options (environment): TESTS=0 (skip the CUDA tests and the CPU-CUDA agreement),
# SIDES, STEPS, SILO=1, BONDS=1 (BONDS_N), PACK_SHAPE,
# PACK=1 (needs trimesh), NAIVE=1 (the plain-Warp floor), PROFILE=1 (per-kernel GPU time), STUDY=1,
# NEWTON=1 (the wdem-Newton coupling's cost, 1e5 spheres on a 1e4-vertex cloth), ANALYSIS=1
# (sim.contacts() and coarse graining on a 1M bed), HEALTH=1 (the health checks' cost, 1M bed), COST=1
# (the resolved contact scheme against the plain one on the 1M bed), BIG=1 (1e7 spheres: the 1M bed tiled 5 x 2), FLOWING=1 (a discharging 1M hopper and a
# turning 1M drum against the settled bed, with and without re-sorting: benchmarks/flowing.py).
# Throughput on an H100 (each under 10 minutes):
#   SIDES="100" ORDER="morton" bash benchmarks/gpu_run.sh             # the 3e9 target at 1M, RESULTS.md
#   SIDES="215" STEPS=500 SETTLE=1.3333 bash benchmarks/gpu_run.sh    # the 1e7 figure (settling takes minutes)
#   NAIVE=1 SIDES="" bash benchmarks/gpu_run.sh                       # the plain-Warp floor
# (SETTLE: the bed's settling time [s], default 0.4 x SIDE / 30; SCHEME: contact schemes to time
# (default both); ORDER: sphere listings to time,
# see throughput.py --order). Compare with the CPU afterwards:
#   python benchmarks/cpu_vs_cuda.py --device cpu --out cpu.npz
#   python benchmarks/cpu_vs_cuda.py --compare cpu.npz out/cuda.npz
# A change's cost against the tree before it, on the same settled 1M bed (old, new, old, new, then
# Hertz-Mindlin); e.g. the resolved contact onset against a16bd41^ (the plain scheme's last tree):
#   git archive a16bd41^ src benchmarks | (mkdir -p .gpu_old && tar -x -C .gpu_old)   # here, once
#   OLD=.gpu_old SIDES="" HEALTH=1 ANALYSIS=1 bash benchmarks/gpu_run.sh
# NCU=1: Nsight Compute on one step kernel of the 1M bed (ncu_details.txt, ncu_sass.csv: the source view).
# FASTTEST=1: the CUDA fast-lists test; SILO_BLOCKS="64 128 256": the silo's wall kernel at those block sizes.
# Owed (not yet measured on an H100): the 1M hopper and drum at the final tree with the defaults (acceptance of
# the flowing scenes; on an H200 at 4986a04 the hopper was 0.797, the drum 1.140), and the hopper with sliced rows
# (on the H200 at 4986a04 its first chunk, with the device's restore after the fast-list switch, ran at 3.05e9,
# against 1.81e9 with the host re-lay at 2b273d6):
#   python benchmarks/flowing.py --device cuda:0 --side 100 --steps 30000 --chunk 5000 --probe 0 \
#     --bed-cache /tmp/bed100.npz --case hopper drum --sort-every 0 --warm-steps 3000 --row-slice 1 8
# the 1M settled bed on an H100 at the final tree (the health survey's fix, 38c234d: on an H100 the survey took
# 5.2 ms per look before, 2.2% with checks on; on an H200 the checks now cost 0.3%), at the default skin and at
# 0.15 of the median radius (on an H200: 4.262e9 at 393 B and 4.325e9 at 380 B with sliced rows):
#   python benchmarks/throughput.py --device cuda:0 --side 100 --steps 1000 --settle 1.3333 --order morton \
#     --bed-cache /tmp/bed100.npz --row-slice 8 --skin 0.15 0.2   (then --row-slice 1)
#   python benchmarks/health_cost.py --device cuda:0 --side 100 --settle 1.3333 --bed-cache /tmp/bed100.npz \
#     --order morton --row-slice 8 --steps 2000 --repeat 3
# the 1e7 figure with ROW_SLICE = 8 (throughput.py --tile 5 2 --row-slice 1 8; on an H200 at 4986a04 3.366e9 at
# 406 B/sphere with slices), and l1_carveout.py on the sliced kernel.
# (Measured on 2026-12-25 (afternoon) on two H200s, RESULTS.md "GPU, 2026-12-25 (afternoon)": the slice windows of
# 128 and 256 with the threads in slice order (removed), warp windows, the whole step's parts (a scratch script), the
# hopper and drum with the defaults and the hopper with slices of 8.)
# The step rate against the L1 / shared split (RESULTS.md "GPU, 2026-12-25 (morning)"):
#   python benchmarks/l1_carveout.py --bed-cache /tmp/bed100.npz --carveout -1 0 5 13 20 30 50 -1
# (Measured on 2026-12-25 (morning) on an H200 and an H100, RESULTS.md "GPU, 2026-12-25 (morning)": throughput.py
# --prefetch, --evict, --eager at 3f64611 (the variants, removed in f1aae2a), the L1 / shared carveout; on the H100
# throughput.py --sm-blocks at f391aa9 (removed in the next commit).)
# To check fast lists by themselves on a new tree (--log-level info prints the switch and every buffer that grows):
#   python benchmarks/flowing.py --device cuda:0 --side 100 --steps 30000 --chunk 5000 --probe 1 --warm-steps 3000 \
#     --bed-cache /tmp/bed100.npz --case hopper drum --sort-every 0 --fast-skin 0 --log-level info
# (Measured on 2026-12-25 (night) on an H100 and an H200, RESULTS.md "GPU, 2026-12-25 (night)": the packed state record and
# half lists with float and fixed-point atomics (scratch variants, removed; throughput.py --half-list 0 1), the 1M hopper
# and drum after the wall buffer grows ahead and at the final tree (H100: 0.805, 1.182), with the log, the CUDA tests of
# test_fast_lists.py and test_walls.py.)
# (Measured on 2026-12-25 (evening) on an H100 and an H200, RESULTS.md "GPU, 2026-12-25 (evening)": NCU (the step
# kernel's source view), FASTTEST, SILO_BLOCKS, throughput.py --prefetch-ids / --max-registers 0 96 88 80, the
# cooperative warp and direct reads (scratch variants, removed), the hopper and drum with fast lists by themselves.)
# (Measured on 2026-12-25 (later) on an H100 and an H200, RESULTS.md "GPU, 2026-12-25 (later)": COST and OLD (b39a293),
# FLOWING hopper with FLOW_FAST_STEPS=150 FLOW_PARTIAL="0 1" (0.812, 0.779), throughput.py --max-registers 0 64 72, the CUDA tests of
# test_fast_lists, test_partial_builds, test_pipeline and test_reorder at 722c3d1; sliced rows and contact-sorted
# blocks in scratch scripts (not kept).)
# (Measured on 2026-12-25 on an H100 (and an H200), RESULTS.md "GPU, 2026-12-25": the step kernel's profile,
# row lanes (removed), contacts first (throughput.py --contacts-first), FLOWING at 835564b, 08d48c1 and 4fcdb19
# (FLOW_FIRST, FLOW_UNROLL; hopper and drum, fast lists and one skin), the CUDA tests of test_fast_lists,
# test_partial_builds, test_pipeline and test_reorder, and the 1M and 1e7 beds at 4fcdb19 (3.390e9, 3.556e9).)
# (Measured on 2026-12-24 (late night) on an H100 and an H200, RESULTS.md "GPU, 2026-12-24 (late night)": FLOWING
# with fast lists, kept candidates, partial builds (FLOW_PARTIAL, FLOW_KEEP_FAST), test_fast_lists and
# test_partial_builds -k cuda.)
# (Measured on 2026-12-24 (night) on an H100 and an H200, RESULTS.md "GPU, 2026-12-24 (night): fast lists ...":
# FLOWING with fast lists at b23c648 and 8e46e49, the drum on the H100, BIG (1e7: 3.149e9), test_fast_lists -k cuda.)
# (Measured on 2026-12-24 (night) on an H200, RESULTS.md "GPU, 2026-12-24 (night)": FLOWING at b39a293, the CUDA
# tests.)
# (Measured on 2026-12-24 (evening) on an H100 and an H200, RESULTS.md "GPU, 2026-12-24 (evening)": FLOWING
# with the diagnostic cases idle-wall and mesh-floor, the step-kernel variants, the kept candidates, PACK (cylinder on
# the H100).
# (Measured on 2026-12-24 (later) on an H100 and an H200, RESULTS.md "GPU, 2026-12-24 (later)": the CUDA tests with
# the folded record, COST, the 1M rate of both schemes, OLD (the tree before the fold), FLOWING with both sort
# settings and both onset schemes, PACK (torus on both cards, cylinder on the H200).
# (Measured on 2026-12-24 on an H200, RESULTS.md: FLOWING (the drum with cached moving-wall candidates), NEWTON.
# Measured on 2026-12-21, RESULTS.md: the 1M rate of both schemes, COST, HEALTH, ANALYSIS, BATCH, OLD, PACK,
# 9M spheres: throughput.py --side 100 --tile 3.)
set -u
out=${OUT:-out}; mkdir -p "$out"
export PYTHONPATH=$PWD/src:${PYTHONPATH:-}
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$out/gpu.txt"
if [ "${TESTS:-1}" != 0 ] && python3 -c "import pytest" 2>/dev/null; then
  (cd tests && timeout 240 python3 -m pytest -q test_pipeline.py test_walls.py test_io.py test_reorder.py -k cuda 2>&1 \
    | tail -8) | tee "$out/pytest_cuda.log"
fi
[ "${TESTS:-1}" != 0 ] && timeout 120 python3 benchmarks/cpu_vs_cuda.py --device cuda:0 --out "$out/cuda.npz" 2>&1 | grep -v '^Module' | tee "$out/cpu_vs_cuda.log"
for side in ${SIDES-100 50 200}; do
  timeout 540 python3 benchmarks/throughput.py --device cuda:0 --side "$side" --steps ${STEPS:-1000} ${SETTLE:+--settle $SETTLE} \
    --order ${ORDER:-lattice} --block-dim 0 256 128 --scheme ${SCHEME:-resolved plain} --json "$out/throughput.jsonl" \
    2>&1 | grep "N="
done
if [ -n "${OLD:-}" ]; then
  bed=${BED:-/tmp/bed100.npz}  # the settled 1M bed, shared by every run below
  for tree in "$OLD" "$PWD" "$OLD" "$PWD"; do
    tag=new; [ "$tree" = "$OLD" ] && tag=old
    (cd "$tree" && PYTHONPATH=$tree/src:${PYTHONPATH:-} timeout 300 python3 benchmarks/throughput.py --device cuda:0 --side 100 \
      --steps 1000 --settle 1.3333 --bed-cache "$bed" --order morton --json "$out/ab_$tag.jsonl" 2>&1 | grep "N=" \
      | sed "s/^/$tag: /")
  done
  timeout 300 python3 benchmarks/throughput.py --device cuda:0 --side 100 --steps 1000 --settle 1.3333 \
    --bed-cache "$bed" --order morton --law hertz --json "$out/hertz.jsonl" 2>&1 | grep "N=" | sed "s/^/hertz: /"
fi
# NEWTON=1 needs newton importable (unzip its wheel onto PYTHONPATH) and a Warp WITH its CPU compiler
# (Newton colours graphs on the CPU); an offline host's Warp pack drops it, so bring it separately:
#   here:  xz -9 -c "$(python -c 'import warp, os; print(os.path.dirname(warp.__file__))')/bin/warp-clang.so" > warp-clang.so.xz
#   there: xz -dc warp-clang.so.xz > "$(python3 -c 'import warp, os; print(os.path.dirname(warp.__file__))')/bin/warp-clang.so"
if [ -n "${NEWTON:-}" ]; then
  timeout 300 python3 benchmarks/newton_coupling.py --device cuda:0 --spheres 100000 --cloth 100 --sub 2 \
    --json "$out/newton.jsonl" 2>&1 | tail -1
  (cd tests && timeout 200 python3 -m pytest -q test_newton.py -x 2>&1 | tail -3)
fi
if [ -n "${ANALYSIS:-}" ]; then  # a settled 1M bed (FRICR 0: its own cache)
  timeout 300 python3 benchmarks/analysis_bench.py --device cuda:0 --sides 100 --grid 100 --settle 1.3333 \
    --bed-cache /tmp/bed100_frictionless_rolling.npz --fabric --out "$out/analysis_cuda.json" 2>&1 | tail -4
fi
if [ -n "${COST:-}" ]; then  # the resolved contact scheme against the plain one, same bed, one process
  timeout 300 python3 benchmarks/speed_vs_error_cost.py --device cuda:0 --side 100 --settle 1.3333 --fricr 0.01 \
    --bed-cache "${BED:-/tmp/bed100.npz}" --json "$out/cost.json" 2>&1 | grep -E "ratio|s_per"
fi
if [ -n "${HEALTH:-}" ]; then  # the health checks' cost (wdem.health): on and off alternately, same bed
  timeout 300 python3 benchmarks/health_cost.py --device cuda:0 --side 100 --settle 1.3333 \
    --bed-cache "${BED:-/tmp/bed100.npz}" --json "$out/health.jsonl" 2>&1 | tail -1
fi
if [ -n "${BIG:-}" ]; then  # 1e7 spheres: the settled 1M bed copied 5 x 2 side by side (no 10M settling run)
  timeout 400 python3 benchmarks/throughput.py --device cuda:0 --side 100 --settle 1.3333 --bed-cache "${BED:-/tmp/bed100.npz}" \
    --tile 5 2 --order morton --steps 500 --repeat 2 --scheme resolved plain --json "$out/big.jsonl" 2>&1 | grep "N="
fi
if [ -n "${SILO:-}" ]; then
  (cd benchmarks && timeout 240 python3 silo.py --device cuda:0 --n 100000 --triangles 10000 --steps 1000 \
    --json "$out/silo.jsonl" 2>&1 | tail -1)
fi
if [ -n "${BONDS:-}" ]; then
  for model in elastic parallel; do
    timeout 240 python3 benchmarks/bonds_bench.py --device cuda:0 --n ${BONDS_N:-1000000} --model $model \
      --json "$out/bonds.jsonl" 2>&1 | tail -2
  done
fi
if [ -n "${PACK:-}" ]; then
  timeout 240 python3 benchmarks/packing.py --device cuda:0 --json "$out/packing.jsonl" 2>&1 | tail -3
  # the dense packer against 3d29fc4's, alternating (PACK_BASE: a folder holding its code, see above)
  timeout 240 python3 benchmarks/packing.py --device cuda:0 --methods dense --baseline 3d29fc4 \
    --shape ${PACK_SHAPE:-torus} ${PACK_BASE:+--baseline-dir $PACK_BASE} --repeat 2 --json "$out/packing.jsonl" 2>&1 \
    | tail -4
fi
if [ -n "${NAIVE:-}" ]; then
  (cd benchmarks && timeout 300 python3 naive_warp.py --device cuda:0 --side 100 --settle 1.3333 --steps 200 --repeat 2 --json "$out/naive.jsonl" 2>&1 | tail -1)
fi
if [ -n "${PROFILE:-}" ]; then
  (cd benchmarks && timeout 200 python3 profile_step.py --device cuda:0 --case bed --side ${PROFILE_SIDE:-100} \
    --json "$out/profile.jsonl" 2>&1 | grep -v '^Module' | tail -40)
  (cd benchmarks && timeout 200 python3 profile_step.py --device cuda:0 --case silo --json "$out/profile.jsonl" 2>&1 \
    | grep -v '^Module' | tail -40)
fi
if [ -n "${STUDY:-}" ]; then
  timeout 300 python3 benchmarks/speed_vs_error.py --device cuda:0 --quick --out "$out/speed_vs_error_cuda" 2>&1 | tail -3
fi
if [ -n "${BATCH:-}" ]; then  # wdem.Batch: 100 variants of a 1e4-sphere bed, one alone, the 100 one after another
  (cd tests && timeout 180 python3 -m pytest -q test_batch.py -k cuda 2>&1 | tail -3) | tee "$out/pytest_batch_cuda.log"
  timeout 540 python3 benchmarks/batch_throughput.py --device cuda:0 --variants ${BATCH_K:-100} --side 22 --steps 1000 \
    --repeat 3 --cache /tmp/bed22.npz --json "$out/batch.jsonl" 2>&1 | grep -v '^Module' | tail -3
  # the same with 32 hardware queues instead of the driver's 8 (more variants' kernels at once)
  CUDA_DEVICE_MAX_CONNECTIONS=32 timeout 540 python3 benchmarks/batch_throughput.py --device cuda:0 \
    --variants ${BATCH_K:-100} --side 22 --steps 1000 --repeat 3 --cache /tmp/bed22.npz --json "$out/batch.jsonl" 2>&1 \
    | grep -v '^Module' | tail -3
fi
if [ -n "${FLOWING:-}" ]; then  # flowing 1M scenes, rate against time, re-sorted every 1000 steps or never
  [ "${TESTS:-1}" != 0 ] && (cd tests && timeout 200 python3 -m pytest -q test_reorder.py test_walls.py test_fast_lists.py -k cuda 2>&1 \
    | tail -2) | tee "$out/pytest_reorder.log"
  timeout 590 python3 benchmarks/flowing.py --device cuda:0 --side 100 --steps ${FLOW_STEPS:-60000} --chunk 5000 \
    --probe 4 --profile --bed-cache ${BED:-/tmp/bed100.npz} --case ${FLOW_CASES:-hopper drum} \
    --sort-every ${FLOW_SORT:-0 1000} --skin ${FLOW_SKIN:-0} ${FLOW_WALL_BLOCK:+--wall-block-dim $FLOW_WALL_BLOCK} \
    --fast-skin ${FLOW_FAST:-0} --fast-steps ${FLOW_FAST_STEPS:-0} --partial ${FLOW_PARTIAL:-0} --keep-fast ${FLOW_KEEP_FAST:-0} \
    --contacts-first ${FLOW_FIRST:-1} --list-unroll ${FLOW_UNROLL:-0} --json "$out/flowing.jsonl" 2>&1 | grep -v "^Module"
fi
if [ -n "${NCU:-}" ]; then  # Nsight Compute on one step kernel of the settled 1M bed, Z-order, with its source view
  ncu_bin=$(command -v ncu || ls /usr/local/cuda*/bin/ncu 2>/dev/null | head -1)
  if [ -z "$ncu_bin" ]; then echo "NCU: no ncu on this host"; else
    timeout 400 "$ncu_bin" --profile-from-start off --kernel-name regex:locals__step_ --launch-count 1 \
      --section SpeedOfLight --section WarpStateStats --section SchedulerStats --section Occupancy \
      --section LaunchStats --section MemoryWorkloadAnalysis --section MemoryWorkloadAnalysis_Tables \
      --section InstructionStats --section SourceCounters --import-source yes -f -o "$out/step" \
      python3 benchmarks/profile_step.py --case bed --side 100 --settle 1.3333 --order morton \
      --bed-cache ${BED:-/tmp/bed100.npz} --steps 3 --lineinfo --profiler-range 2>&1 | grep -v "^Module" | tail -15
    "$ncu_bin" -i "$out/step.ncu-rep" --page details > "$out/ncu_details.txt" 2>&1
    "$ncu_bin" -i "$out/step.ncu-rep" --page source --csv --print-source sass > "$out/ncu_sass.csv" 2>&1 \
      || "$ncu_bin" -i "$out/step.ncu-rep" --page source --csv > "$out/ncu_sass.csv" 2>&1
    "$ncu_bin" -i "$out/step.ncu-rep" --page source --csv --print-source cuda > "$out/ncu_cuda.csv" 2>&1
    ls -la "$out"/ncu_* ; head -c 600 "$out/ncu_sass.csv"
  fi
fi
if [ -n "${FASTTEST:-}" ]; then  # owed: the CUDA fast-lists test with FAST_STEPS pinned to 50
  (cd tests && timeout 300 python3 -m pytest -q test_fast_lists.py -k cuda 2>&1 | tail -3) | tee "$out/pytest_fast_cuda.log"
fi
if [ -n "${SILO_BLOCKS:-}" ]; then  # owed: the silo bench's mesh-wall kernel at several block sizes
  for b in $SILO_BLOCKS; do
    timeout 200 python3 benchmarks/silo.py --device cuda:0 --wall-block-dim "$b" --json "$out/silo_blocks.jsonl" 2>&1 \
      | grep -v "^Module" | tail -2 | sed "s/^/block $b: /"
  done
fi
