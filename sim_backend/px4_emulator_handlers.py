"""Inbound MAVLink handling of the PX4 emulator: commands, setpoints, PARAM protocol, TIMESYNC.

A mixin of :class:`sim_backend.px4_emulator.Px4Emulator`, which provides ``ap`` (the Autopilot),
``params``, ``rates`` / ``_next`` (stream schedule), ``max_total``, ``t``, ``send()`` and ``_log()``.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from aerial_station.backends import px4_mapping as mp
from sim_backend import px4_emulator_streams as streams
from sim_backend.px4_emulator_autopilot import MAV_RESULT_ACCEPTED, MAV_RESULT_UNSUPPORTED, Setpoint

M = mavlink2
INT_PARAMS = {"COM_OBL_RC_ACT"}


def _int(x: float) -> int:
    return int(round(x)) if math.isfinite(x) else 0


class MessageHandlers:
    def _handle(self, m) -> None:
        kind = m.get_type()
        sysid = self.config.system_id
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            if m.target_system in (0, sysid):
                self._command(m)
        elif kind == "SET_ATTITUDE_TARGET" and m.target_system in (0, sysid):
            self._attitude_target(m)
        elif kind == "SET_ACTUATOR_CONTROL_TARGET" and m.target_system in (0, sysid):
            sp = Setpoint(**{k: v for k, v in vars(self.ap.sp).items()})
            sp.kind = "actuator"
            arr = np.array(m.controls, dtype=float)
            if np.all(np.isfinite(arr)):
                if m.group_mlx == 0:
                    sp.rotor_controls = arr
                elif m.group_mlx == 1:
                    sp.tilt_controls = arr
                self.ap.on_setpoint(sp, self.t)
        elif kind == "TIMESYNC":
            if m.tc1 == 0:
                self.send(M.MAVLink_timesync_message(int(self.t * 1e9), m.ts1))
        elif kind == "PARAM_REQUEST_LIST":
            for i, name in enumerate(self.params):
                self._param_value(name, i)
        elif kind == "PARAM_REQUEST_READ":
            names = list(self.params)
            pid = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
            if pid in self.params:
                self._param_value(pid, names.index(pid))
            elif 0 <= m.param_index < len(names):
                self._param_value(names[m.param_index], m.param_index)
        elif kind == "PARAM_SET":
            pid = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
            if pid in self.params:
                is_int = pid in INT_PARAMS
                ptype = M.MAV_PARAM_TYPE_INT32 if is_int else m.param_type
                value = streams.param_decode(m.param_value, ptype)
                self.params[pid] = int(value) if is_int else float(value)
                self._log(f"param {pid} = {self.params[pid]}")
                self._param_value(pid, list(self.params).index(pid))

    def _param_value(self, name: str, index: int) -> None:
        value, ptype = streams.param_encode(self.params[name], name in INT_PARAMS)
        self.send(M.MAVLink_param_value_message(name.encode(), value, ptype, len(self.params), index))

    def _attitude_target(self, m) -> None:
        try:
            R_d = mp.R_world_body_from_quat_ned_frd(m.q)
        except ValueError:
            return
        if m.type_mask & mp.TYPEMASK_THRUST_BODY_SET:
            tb = mp.thrust_body_from_msgbuf(m.get_msgbuf())
            if tb is None:
                return
            force = mp.force_body_flu(np.clip(tb, -1, 1), self.max_total)
            kind = "thrust_body"
        else:
            force = np.array([0.0, 0.0, float(np.clip(m.thrust, 0, 1)) * self.max_total])
            kind = "attitude"
        if not mp.all_finite(force):
            return
        self.ap.on_setpoint(Setpoint(kind=kind, R_world_body_d=R_d, force_body=force), self.t)

    def _command(self, m) -> None:
        cmd, t = m.command, self.t
        text = ""
        p1, p2, p3 = (_int(x) for x in (m.param1, m.param2, m.param3))  # NaN / unset -> 0
        if cmd == M.MAV_CMD_DO_SET_MODE:
            if not p1 & mp.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                result, text = MAV_RESULT_UNSUPPORTED, "Only custom (PX4) modes are supported"
            else:
                result, text = self.ap.set_mode(p2, p3, t)
        elif cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            result, text = self.ap.arm(p1 == 1, p2 == 21196, t)
        elif cmd == M.MAV_CMD_NAV_LAND:
            result, text = self.ap.set_mode(mp.MAIN_AUTO, mp.SUB_AUTO_LAND, t)
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(p1, m.param2 if math.isfinite(m.param2) else 0.0)
        elif cmd == M.MAV_CMD_REQUEST_MESSAGE:
            result = self._request_message(p1)
        elif cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result = self._request_message(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        else:
            result = MAV_RESULT_UNSUPPORTED
        if text:  # like PX4: the reason first (mavlink_log_critical), then the ack
            self.send(M.MAVLink_statustext_message(M.MAV_SEVERITY_CRITICAL, text.encode()[:50]))
            self._log(text)
        self.send(M.MAVLink_command_ack_message(cmd, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()))

    def _set_interval(self, msg_id: int, interval_us: float) -> int:
        if msg_id not in streams.DEFAULT_RATES:
            return MAV_RESULT_UNSUPPORTED
        if interval_us < 0:
            self.rates[msg_id] = math.inf
        elif interval_us == 0:
            self.rates[msg_id] = 1.0 / streams.DEFAULT_RATES[msg_id]
        else:
            self.rates[msg_id] = max(interval_us * 1e-6, 1e-3)
        self._next[msg_id] = self.t
        return MAV_RESULT_ACCEPTED

    def _request_message(self, msg_id: int) -> int:
        if msg_id == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self.send(streams.autopilot_version())
            return MAV_RESULT_ACCEPTED
        if msg_id in streams.DEFAULT_RATES:
            self._next[msg_id] = self.t
            return MAV_RESULT_ACCEPTED
        return MAV_RESULT_UNSUPPORTED
