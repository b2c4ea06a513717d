#!/usr/bin/env bash
# The torch backend on a CUDA GPU, in one go: what docs/results/frequency.md's GPU numbers
# come from. Run it from anywhere on a machine with an NVIDIA GPU:
#
#   scripts/gpu_check.sh [OUT]      # OUT: the output folder, default out/gpu_check
#
# 1. installs the package with its gpu and test extras (PyTorch from PyPI, a CUDA build)
#    into the active virtual environment, or into .venv (created if missing) if none is;
# 2. stops with a clear message unless PyTorch sees a CUDA device;
# 3. runs the torch backend's tests on the GPU: the filter's shared tests and the backend's
#    own, eagerly (IJPF_TORCH_COMPILE=0, quick), then the ones that compile the step and
#    capture it as a CUDA graph (marked slow);
# 4. ijpf experiment frequency: Table III by the paper's protocol (10,000 particles, 10,000
#    updates, 20 repetitions; the numba CPU filter and the torch backend on CUDA);
# 5. ijpf bench filter --backend torch --particles 10000 100000 1000000 --json (d = 3 and 6;
#    the slow NumPy reference once per cell, to keep the whole check under ten minutes).
#
# OUT receives: environment.txt (GPU, driver, PyTorch, CPU), tests.log, frequency/
# (summary.json, tables.md, timings.csv, figures/), bench_filter.json, bench_filter.log,
# summary.md (the numbers to copy beside the paper's 932.64 Hz) and gpu_check.log.
set -euo pipefail

ROOT="$(cd "$(dirname "$0")/.." && pwd)"
cd "$ROOT"
OUT="${1:-out/gpu_check}"
mkdir -p "$OUT"
OUT="$(cd "$OUT" && pwd)"
exec > >(tee "$OUT/gpu_check.log") 2>&1
START=$SECONDS
stage() { echo; echo "== [$((SECONDS - START)) s] $*"; }

stage "1/5 install the gpu and test extras"
if [ -z "${VIRTUAL_ENV:-}" ]; then
    [ -d .venv ] || python3 -m venv .venv
    . .venv/bin/activate
fi
echo "environment: $VIRTUAL_ENV"
python -m pip install --quiet --upgrade pip
python -m pip install --quiet -e ".[gpu,test]"

stage "2/5 is there a CUDA device?"
if ! python - <<'EOF'
import sys

import torch

if not torch.cuda.is_available():
    build = torch.version.cuda
    why = (f"PyTorch {torch.__version__} is a CPU-only build: install a CUDA build "
           "(pip uninstall torch, then pip install torch from PyPI or the wheel for your "
           "driver from pytorch.org)" if build is None else
           f"PyTorch {torch.__version__} (CUDA {build}) sees no CUDA device: is there an "
           "NVIDIA GPU and a driver (nvidia-smi)?")
    print(f"gpu_check: no CUDA device, nothing to check: {why}", file=sys.stderr)
    sys.exit(1)
print(f"PyTorch {torch.__version__}, CUDA {torch.version.cuda}, "
      f"device 0: {torch.cuda.get_device_name(0)}")
EOF
then
    exit 1
fi
{
    date -u "+%Y-%m-%d %H:%M UTC"
    (nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader \
        || echo "nvidia-smi: not available")
    python -c "import torch; print('torch', torch.__version__, 'cuda', torch.version.cuda)"
    python -c "import numba; print('numba', numba.__version__, 'threads', numba.get_num_threads())"
    (grep -m1 "model name" /proc/cpuinfo || true)
    echo "logical cores: $(nproc)"
    git -C "$ROOT" log -1 --format="commit %H %s" 2>/dev/null || true
} | tee "$OUT/environment.txt"

stage "3/5 the torch backend's tests on CUDA"
{
    IJPF_TORCH_COMPILE=0 python -m pytest -q -n 0 -k torch \
        tests/core/test_particle_filter.py tests/core/test_torch_backend.py \
        tests/core/test_bench_filter.py tests/experiments/test_experiment_frequency.py
    python -m pytest -q -n 0 -m slow tests/core/test_torch_backend.py
} 2>&1 | tee "$OUT/tests.log"

stage "4/5 ijpf experiment frequency (Table III)"
ijpf experiment frequency --implementations numba,torch-cuda --out "$OUT/frequency" \
    --no_progress

stage "5/5 ijpf bench filter --backend torch"
ijpf bench filter --backend torch --particles 10000 100000 1000000 --reference_repeats 1 \
    --json --no_progress > "$OUT/bench_filter.json" 2> "$OUT/bench_filter.log"

python - "$OUT" <<'EOF' | tee "$OUT/summary.md"
import json
import sys
from pathlib import Path

out = Path(sys.argv[1])
device = (out / "environment.txt").read_text().splitlines()[1]
print(f"# GPU check ({device})\n")
print((out / "frequency" / "tables.md").read_text())
print("## ijpf bench filter --backend torch --particles 10000 100000 1000000 "
      "--reference_repeats 1 --json\n")
print("| N | d | updates per run | updates/s median [min, max] | device |")
print("|---|---|---|---|---|")
for r in json.loads((out / "bench_filter.json").read_text()):
    print(f"| {r['particles']:,} | {r['dims']} | {r['iterations']:,} | {r['hz_median']:,.0f} "
          f"[{r['hz_min']:,.0f}, {r['hz_max']:,.0f}] | {r['device']} |")
EOF
stage "done in $((SECONDS - START)) s: $OUT"
