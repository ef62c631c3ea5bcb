#!/usr/bin/env bash
# The GPU run of issue 16 (item 8): the campaign kernel's sample-steps/s in float32 and float64
# at N = 10^4, 10^5, 10^6 and the main job's sweep (10 000 samples of the paper_dispersion
# physics, 18 s), on the default JAX device. Self-contained: no network; needs JAX (with CUDA),
# NumPy, SciPy; not pydantic or PyYAML (the plant comes prepared in benchmarks/gpu_plant.pkl,
# see benchmarks/gpu_bench.py; where pydantic is installed it is prepared afresh first).
# Writes gpu_bench.json and gpu_bench.md into $OUT (else benchmarks/); about 5 minutes on one
# H100 by design (--budget-s 330 starts nothing later and times only the chunks that fit; a
# hard stop at 450 s). Extra arguments go to gpu_bench.py, e.g. `benchmarks/gpu.sh --quick`.
set -euo pipefail
cd "$(dirname "$0")/.."
plant=benchmarks/gpu_plant.pkl
if python -c "import pydantic, yaml" 2>/dev/null; then
    fresh="$(mktemp -d)/gpu_plant.pkl"
    python -m benchmarks.gpu_bench --prepare --plant "$fresh" && plant="$fresh"
fi
command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,memory.total,driver_version \
    --format=csv,noheader || true
python -c "import jax; print('jax', jax.__version__, jax.devices())"
exec timeout 450 python benchmarks/gpu_bench.py --plant "$plant" --budget-s 330 "$@"
