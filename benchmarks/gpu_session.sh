#!/usr/bin/env bash
# The measurements behind docs/performance.md, on a GPU machine, from the repository root:
#
#   bash benchmarks/gpu_session.sh TARGET...      (files under $OUT, default ./runs/perf)
#
# Targets (each is one or more plain commands; docs/performance.md lists the same commands):
#   fig5       sweeps/fig5.toml twice against a fresh compile cache (cold, then warm), the batch-1 step
#              of the same settings, each run's timeline and the cold-against-warm map comparison
#   fig5_reference  the paper's map with the reference protocol (mjx-walker sweep fig5_reference)
#   fused      the fused backend (sim.backend = pallas): agreement with XLA, latency and throughput, raw rows beside
#              the compiled MuJoCo C baseline (needs numba) and JAX on 16 CPU devices, fig5 cold and warm against XLA
#   kernel     the fused kernel alone (benchmarks/kernel_compile.py): lowering, compile and us a step at 1 and 65,536
#              cases, without and with the walker's parameters as constants (what the engine compiles), and its
#              agreement with the XLA chunk at 4,096 pushed cases
#   calibrate  one calibration generation (configs/calibrate.toml, population 512 x 4 modes, 60 s horizon) on the
#              fused backend with the fast settings, 4 generations (the first with its compile)
#   raw        raw steps/s of the planar dynamics at 16,384 / 65,536 cases, MJX on the host CPU with 1 / 4 / 16
#              forced devices, MuJoCo C in 16 processes (one bench call)
#   raw_mjx    raw steps/s of MJX's dynamics (the default) at 1 / 16,384 cases
#   kernels    kernels per compiled step, MJX's dynamics and the planar ones (batch 1,024)
#   smoke      the smoke sweep (a check that the machine works)
# Anything else is run as a shell command.
#
# Offline machines: wheels placed in .whl/ are installed into /tmp/site first; otherwise the package must be
# installed (pip install -e .).
set -u
if compgen -G ".whl/*.whl" > /dev/null; then
  # (with their bytecode: a host that sets PYTHONDONTWRITEBYTECODE would otherwise compile every import's source
  # in every process, seconds of a sweep's wall)
  python3 -m pip install -q --no-index --no-deps --no-cache-dir --upgrade --target /tmp/site .whl/*.whl
  export PYTHONPATH=/tmp/site:$PWD
  python3 -m compileall -q mjx_walker benchmarks > /dev/null  # the package's own bytecode, as pip install leaves it
fi
export PYTHONUNBUFFERED=1 NCCL_NVLS_ENABLE=0
OUT=${OUT:-$PWD/runs/perf}; W=/tmp/mjx-walker-perf; mkdir -p "$OUT" "$W"
pack() { tar czf "$OUT/results.tgz" --exclude=checkpoint.npz --exclude="./xla*" -C "$W" . 2>/dev/null; cp "$W/log.txt" "$OUT/log.txt" 2>/dev/null; }
run() { echo "== $(date +%T) $*" | tee -a "$W/log.txt"; "$@" 2>&1 | tee -a "$W/log.txt" | grep -v "it/s\]\|case-s \[" | tail -40; pack; }
mj() { run python3 -m mjx_walker.cli "$@"; }
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee -a "$W/log.txt"
python3 -c "import jax, mujoco; print('jax', jax.__version__, 'mujoco', mujoco.__version__, jax.devices())" | tee -a "$W/log.txt"
FAST="--set sim.dynamics=planar --set sim.dt_s=0.001 --set sim.contact_damping=implicit"  # the batch-1 row's step = fig5's
for target in "$@"; do
  case $target in
    fig5)
      export MJX_WALKER_CACHE_DIR=$W/xla_fig5; rm -rf "$MJX_WALKER_CACHE_DIR"   # cold: an empty persistent cache
      for run_name in cold warm; do
        mj bench --batches 1 --seconds 1 --mujoco-c 0 $FAST --set sim.backend=pallas --sweep fig5 --sweep-out "$W/fig5_$run_name" \
          --out "$W/bench_fig5_$run_name.json" --quiet
        run python3 benchmarks/sweep_timeline.py "$W/fig5_$run_name" --out "$W/timeline_fig5_$run_name.json"
      done
      mj compare "$W/fig5_cold" "$W/fig5_warm" --out "$W/compare_fig5_cold_vs_warm.json"
      mj findings "$W/fig5_warm"
      unset MJX_WALKER_CACHE_DIR ;;
    fig5_reference) mj sweep fig5_reference --out "$W/fig5_reference" --quiet ;;
    fused)   # the fused backend: agreement with XLA and us/step at 1 / 4,096 / 65,536 cases; raw rows beside this
             # host's CPU baselines (0.5 ms explicit: MuJoCo C's dt and ground) and the ratio; fig5 cold and warm
      run python3 benchmarks/fused_step.py --check-cases 256 --check-steps 1000 --batches 1 4096 65536 --steps 1000 \
        --out "$W/fused_step.json"
      mj bench --batches 1 65536 --seconds 1 --mujoco-c 16 --cpu-devices 16 --cpu-batch 1024 --set sim.dynamics=planar \
        --set sim.backend=pallas --out "$W/bench_raw_pallas_vs_cpu.json" --quiet
      export MJX_WALKER_CACHE_DIR=$W/xla_fused; rm -rf "$MJX_WALKER_CACHE_DIR"
      for run_name in cold warm; do
        mj bench --batches 1 --seconds 1 --mujoco-c 0 $FAST --set sim.backend=pallas --sweep fig5 --sweep-set sim.backend=pallas \
          --sweep-out "$W/fig5_pallas_$run_name" --out "$W/bench_fig5_pallas_$run_name.json" --quiet
      done
      unset MJX_WALKER_CACHE_DIR
      mj sweep fig5 --out "$W/fig5_xla" --quiet
      mj compare "$W/fig5_xla" "$W/fig5_pallas_warm" --out "$W/compare_fig5_xla_vs_pallas.json" ;;
    kernel)
      for k in none walker; do for c in 1 65536; do
        run python3 benchmarks/kernel_compile.py --cases $c --repeats 5 --constants $k --out "$W/kernel_${k}_$c.json"
      done; done
      run python3 benchmarks/kernel_compile.py --cases 4096 --check-launches 3 --constants walker --out "$W/kernel_check.json" ;;
    calibrate) mj bench --batches --mujoco-c 0 $FAST --set sim.backend=pallas --calibrate configs/calibrate.toml \
                 --generations 4 --out "$W/bench_calibrate.json" --quiet ;;
    raw) mj bench --batches 16384 65536 --seconds 1 --mujoco-c 16 --cpu-devices 1 4 16 --cpu-batch 256 \
           --set sim.dynamics=planar --out "$W/bench_raw.json" --quiet ;;
    raw_mjx) mj bench --batches 1 16384 --seconds 1 --mujoco-c 0 --out "$W/bench_raw_mjx.json" --quiet ;;
    kernels) run python3 benchmarks/step_kernels.py --batch 1024 --out "$W/kernels_mjx.json"
             run python3 benchmarks/step_kernels.py --batch 1024 --set sim.dynamics=planar --out "$W/kernels_planar.json" ;;
    smoke) mj sweep smoke --out "$W/smoke" --quiet ;;
    *) run bash -c "$target" ;;
  esac
done
pack
