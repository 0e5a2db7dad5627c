#!/usr/bin/env bash
# The H100 runs recorded in benchmarks/RESULTS.md. Run from the project root on a CUDA host
# with warp-lang importable; results go to ${OUT:-out}/.
set -u
out=${OUT:-out}; mkdir -p "$out"
export PYTHONPATH=src:${PYTHONPATH:-}
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$out/gpu.txt"
python3 benchmarks/cpu_vs_cuda.py --device cuda:0 --out "$out/cuda.npz" 2>&1 | tee "$out/cpu_vs_cuda.log"
for side in ${SIDES:-50 100}; do
  python3 benchmarks/throughput.py --device cuda:0 --side "$side" --steps ${STEPS:-1000} --json "$out/throughput.jsonl" 2>&1 | tail -3
done
