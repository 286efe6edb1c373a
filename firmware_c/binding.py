"""ctypes view of the C firmware's ABI (src/fw.h).  The layouts are checked against the
library's own sizeof at load (fw_abi_size), so a header change that is not mirrored here fails
at once with one line, never as a corrupted struct."""
from __future__ import annotations

import ctypes as C
from pathlib import Path

from hal.codec import Drop

MAX_CHANNELS = 3
MAX_TX = 8
FRAME_MAX_DATA = 64
FRAME_EXTENDED, FRAME_REMOTE, FRAME_ERROR, FRAME_FD = 1, 2, 4, 8
SRC_STRAIN0, SRC_STRAIN1, SRC_TIP_ACCEL, SRC_COUNT = 0, 1, 2, 3
SOURCES = {("StrainSample", "Strain0"): SRC_STRAIN0, ("StrainSample", "Strain1"): SRC_STRAIN1, ("TipAccel", "TipAcceleration"): SRC_TIP_ACCEL}
ACCUMULATIONS = {"increment": 0, "rectangular": 1}


class Reason(C.Structure):
    _fields_ = [("a", C.c_double), ("b", C.c_double), ("c", C.c_double), ("kind", C.c_uint8)]


WHY_NONE, WHY_NOT_FINITE, WHY_OUTSIDE_LIMITS, WHY_TOO_FAST, WHY_JUMP = range(5)


class ZReason(C.Structure):
    _fields_ = [("value", C.c_double), ("kind", C.c_uint8), ("channel", C.c_uint8)]


ZWHY_NONE, ZWHY_MOVING, ZWHY_NO_SAMPLE, ZWHY_SPREAD, ZWHY_OFFSET, ZWHY_ARM_REFUSED, ZWHY_INTERRUPTED, ZWHY_NO_HUB = range(8)


def structs(real):
    """The ABI structs for a real type (c_double on the host build, c_float on the target's)."""

    class ChannelCfg(C.Structure):
        _fields_ = [("kf", real), ("range_f", C.c_double), ("scale", C.c_double), ("zero_max_offset_f", C.c_double),
                    ("zero_max_spread_f", C.c_double), ("drift_warn_f", C.c_double), ("drift_limit_f", C.c_double),
                    ("source", C.c_uint8), ("has_status", C.c_uint8)]

    class Config(C.Structure):
        _fields_ = [("kp_nm_per_rad", real), ("kv_nms_per_rad", real), ("torque_limit_nm", real), ("theta_f_rad", real),
                    ("theta_min_rad", C.c_double), ("theta_max_rad", C.c_double), ("theta_margin_rad", C.c_double),
                    ("max_hub_velocity_rad_s", C.c_double), ("encoder_step_rad", C.c_double), ("max_input_age_s", C.c_double), ("channel_fade_s", C.c_double),
                    ("channel_recover_s", C.c_double), ("driver_ready_timeout_s", C.c_double), ("zero_max_velocity_rad_s", C.c_double),
                    ("zero_ticks", C.c_uint32), ("drift_ticks", C.c_uint32), ("overrun_fault_count", C.c_uint32),
                    ("bus_fault_ticks", C.c_uint32), ("has_torque_limit", C.c_uint8), ("accumulation", C.c_uint8),
                    ("n_channels", C.c_uint8), ("channels", ChannelCfg * MAX_CHANNELS)]

    class Record(C.Structure):
        _fields_ = [("t_s", C.c_double), ("theta_rad", real), ("thetadot_rad_s", real), ("f", real * MAX_CHANNELS),
                    ("integrals", real * MAX_CHANNELS), ("tau_raw_nm", real), ("tau_nm", real), ("v_ctrl", real), ("dt_margin", real),
                    ("setpoint_rad", real), ("faults", C.c_uint16), ("state", C.c_uint8), ("has_out", C.c_uint8),
                    ("joint_seen", C.c_uint8), ("f_seen", C.c_uint8), ("active", C.c_uint8)]

    class View(C.Structure):
        _fields_ = [("kp_nm_per_rad", real), ("kv_nms_per_rad", real), ("kf", real * MAX_CHANNELS), ("theta_f_rad", real),
                    ("integrals", real * MAX_CHANNELS), ("v_ctrl", real), ("dt_margin", real), ("tau_nm", real), ("theta_rad", C.c_double),
                    ("fault_reason", Reason), ("refusal_reason", Reason), ("zero_offsets", C.c_double * MAX_CHANNELS),
                    ("running_since", C.c_double), ("refusal_zreason", ZReason), ("refusal_theta", C.c_double),
                    ("overruns", C.c_uint32), ("requests", C.c_uint32), ("faults", C.c_uint16), ("channel_flags", C.c_uint16),
                    ("refusal_flags", C.c_uint16), ("state", C.c_uint8), ("last_result", C.c_uint8), ("active_channels", C.c_uint8),
                    ("refusal", C.c_uint8), ("op_counter_echo", C.c_uint8), ("theta_seen", C.c_uint8), ("ch_active", C.c_uint8),
                    ("out_ok", C.c_uint8), ("zero_state", C.c_uint8), ("has_running_since", C.c_uint8), ("refusal_theta_seen", C.c_uint8), ("joint_seen", C.c_uint8),
                    ("driver_status", C.c_uint8)]

    return ChannelCfg, Config, Record, View


class Frame(C.Structure):
    _fields_ = [("id", C.c_uint32), ("len", C.c_uint8), ("flags", C.c_uint8), ("data", C.c_uint8 * FRAME_MAX_DATA)]


class E2EStats(C.Structure):
    _fields_ = [("received", C.c_uint32), ("accepted", C.c_uint32), ("ignored", C.c_uint32), ("lost", C.c_uint32),
                ("dropped", C.c_uint32 * len(Drop))]


ChannelCfg, Config, Record, View = structs(C.c_double)


class ABIError(RuntimeError):
    pass


def load(path: Path) -> C.CDLL:
    lib = C.CDLL(str(path))
    lib.fw_abi_size.restype = C.c_size_t
    lib.fw_abi_size.argtypes = [C.c_int]
    for i, (name, cls) in enumerate([("fw_config_t", Config), ("fw_frame_t", Frame), ("fw_record_t", Record),
                                     ("fw_e2e_stats_t", E2EStats)], start=1):
        if lib.fw_abi_size(i) != C.sizeof(cls):
            raise ABIError(f"{path}: {name} is {lib.fw_abi_size(i)} bytes in C, {C.sizeof(cls)} in firmware_c/binding.py")
    if lib.fw_abi_size(6) != C.sizeof(View):
        raise ABIError(f"{path}: fw_view_t is {lib.fw_abi_size(6)} bytes in C, {C.sizeof(View)} in firmware_c/binding.py")
    if lib.fw_abi_size(5) != C.sizeof(C.c_double):
        raise ABIError(f"{path}: the host build's real type is not double")
    P = C.c_void_p
    lib.fw_init.argtypes = [P, C.POINTER(Config)]
    lib.fw_boot.argtypes = [P]
    lib.fw_tick.restype = C.c_size_t
    lib.fw_tick.argtypes = [P, C.c_double, C.c_double, C.POINTER(Frame), C.c_size_t, C.POINTER(Frame), C.c_size_t]
    lib.fw_receive.argtypes = [P, C.c_double, C.POINTER(Frame)]
    lib.fw_read.argtypes = [P, C.c_double, C.POINTER(Frame), C.c_size_t]
    lib.fw_tx_result.argtypes = [P, C.c_bool]
    lib.fw_note_overruns.argtypes = [P, C.c_uint32]
    lib.fw_safe_stop.restype = C.c_size_t
    lib.fw_safe_stop.argtypes = [P, C.POINTER(Frame), C.c_size_t]
    lib.fw_port_updates.restype = C.c_uint32
    lib.fw_port_updates.argtypes = [P, C.c_int]
    lib.fw_view.argtypes = [P, C.POINTER(View)]
    lib.fw_last_record.restype = C.POINTER(Record)
    lib.fw_last_record.argtypes = [P]
    lib.fw_e2e_stats.restype = C.POINTER(E2EStats)
    lib.fw_e2e_stats.argtypes = [P]
    return lib


def make_config(fw_config, sources, bus_fault_ticks: int = 3, cls=Config):
    """A fw_config_t from a firmware_model FirmwareConfig and the channels' bus sources."""
    g, lim = fw_config.gains, fw_config.limits
    chans = g.channels
    if len(chans) > MAX_CHANNELS:
        raise ValueError(f"the C firmware has {MAX_CHANNELS} channels at most, the rig {len(chans)}")
    c = cls()
    c.kp_nm_per_rad, c.kv_nms_per_rad = g.kp_nm_per_rad, g.kv_nms_per_rad
    c.has_torque_limit = lim.torque_limit_nm is not None
    c.torque_limit_nm = lim.torque_limit_nm or 0.0
    c.theta_min_rad, c.theta_max_rad, c.theta_f_rad = lim.theta_min_rad, lim.theta_max_rad, fw_config.theta_f_rad
    c.theta_margin_rad, c.max_hub_velocity_rad_s, c.encoder_step_rad = lim.theta_margin_rad, lim.max_hub_velocity_rad_s, lim.encoder_step_rad
    c.max_input_age_s, c.channel_fade_s = fw_config.max_input_age_s, fw_config.channel_fade_s
    c.channel_recover_s, c.driver_ready_timeout_s = fw_config.channel_recover_s, fw_config.driver_ready_timeout_s
    c.overrun_fault_count, c.bus_fault_ticks = fw_config.overrun_fault_count, bus_fault_ticks
    c.zero_max_velocity_rad_s, c.zero_ticks = fw_config.zero_max_velocity_rad_s, fw_config.zero_ticks
    c.drift_ticks = max(1, int(round(fw_config.drift_window_s * fw_config.rate_hz)))  # (Firmware.__init__'s)
    c.accumulation = ACCUMULATIONS[fw_config.accumulation]
    c.n_channels = len(chans)
    for i, (ch, src) in enumerate(zip(chans, sources)):
        key = (src.message, src.signal)
        if key not in SOURCES:
            raise ValueError(f"channel {i}: the C firmware reads no {src.message}.{src.signal}")
        c.channels[i].kf, c.channels[i].range_f, c.channels[i].scale = ch.kf, ch.range_f, src.scale
        c.channels[i].source = SOURCES[key]
        c.channels[i].zero_max_offset_f, c.channels[i].zero_max_spread_f = ch.zero_max_offset_f, ch.zero_max_spread_f
        c.channels[i].drift_warn_f, c.channels[i].drift_limit_f = ch.drift_warn_f, ch.drift_limit_f
        c.channels[i].has_status = src.status_signal is not None
    return c
