"""`flexrig bench --quick --json` runs and reports every figure with its baseline.  No timing is
asserted here (these machines are shared and noisy): the numbers live in the bench's output."""
import json
import subprocess
import sys

KEYS = ["tick_us_median", "tick_us_p99", "rt_period_err_us_p99", "rt_baseline_period_err_us_p99", "rt_missed", "rt_baseline_missed",
        "lockstep_rtf_bus", "lockstep_rtf_direct", "zoh_speedup_vs_rk45", "zoh_max_err", "rk45_max_err", "bus_load_pct",
        "sweep_case_ticks_per_s", "sim_peak_rss_mb", "identify_s", "tune_s", "soak_sim_mb_per_hour", "soak_rig_mb_per_hour", "soak_firmware_mb_per_hour",
        # the baselines beside them
        "tick_baseline_same_work_us_p99", "tick_host_ref_us_median", "lockstep_rtf_bus_stock_virtual", "lockstep_rtf_direct_firmware",
        "cia402_bus_load_pct", "lockstep_rtf_bus_cia402", "lockstep_rtf_bus_flexrig_profile", "identify_one_simulation_s", "tune_plain_sweep_s",
        "hub_direct_rtf_compiled", "hub_direct_rtf_firmware"]


def test_bench_quick_reports_every_key():
    r = subprocess.run([sys.executable, "-m", "flexrig", "bench", "--quick", "--json"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    for k in KEYS:
        assert k in out, k
    assert set(out["bus_load_pct"]) == set(out["cia402_bus_load_pct"]) == {"125000", "250000", "500000", "1000000"}
    assert out["zoh_max_err"] < out["rk45_max_err"]  # exact stepping is more accurate than RK45 at rtol 1e-6
    assert set(out["rt_privileges"]) == {"sched_fifo", "mlockall", "gil_switch_interval_s", "gc_frozen", "gc_disabled"}
    assert out["lockstep_direct_engine"] == "compiled"  # numba is in the test extras, and the paper's case is in scope
    assert out["hub_direct_engine"] == "compiled"  # and so is the real hub's
    assert out["tick_state"] == "RUNNING" and out["tick_faults"] == "0"  # the timed ticks were real control ticks
    if "tick_c_unavailable" not in out:  # the C firmware's figures, where a C compiler is
        for k in ["tick_c_us_median", "tick_c_us_p99", "tick_c_core_us_median", "tick_c_baseline_same_work_us_p99", "rt_c_compute_us_p99",
                  "rt_c_period_err_us_p99", "rt_c_missed", "rt_c_baseline_period_err_us_p99"]:
            assert k in out, k
        assert out["tick_c_state"] == "RUNNING" and out["tick_c_faults"] == "0"
        assert "target_unavailable" in out or out["target_instructions_per_tick_median"] > 0


def test_a_child_of_a_large_process_reports_its_own_peak_memory_not_its_parents():
    # the soak's figures are the processes' own peaks: getrusage's ru_maxrss would report the
    # parent's size for a child started by a large parent (the bench is one)
    parent = ("import subprocess, sys; big = bytearray(400 << 20); big[::4096] = b'x' * len(big[::4096]); "
              "print(subprocess.run([sys.executable, '-c', 'from flexrig.simrun import peak_rss_mb; print(peak_rss_mb())'], "
              "capture_output=True, text=True, check=True).stdout)")
    r = subprocess.run([sys.executable, "-c", parent], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert 1.0 < float(r.stdout) < 200.0  # the child imports numpy and scipy only (about 60 MB), the parent holds 400 MB
