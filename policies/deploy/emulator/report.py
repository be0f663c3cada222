"""What the emulator ran: the applied-segment log and the run report (JSON) the CLI writes."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

from envs.jsonable import jsonable
from envs.robot.trapezoid import Segment
from envs.task import tolerances
from policies.deploy.camera_report import target_to_dict

if TYPE_CHECKING:
    from policies.deploy.emulator.mcu import Emulator
from policies.deploy import protocol as p


@dataclass
class AppliedSegment:
    """One SEGMENT that started on the controller (the applied-segment log)."""

    seq: int
    t: float  # simulated time it started [s]
    mode: str
    cmd: p.SegmentCmd
    segment: Segment  # what the MCU planned from its own setpoint
    config: p.Config

    def record(self) -> dict[str, Any]:
        """The segment's row in the applied-segment log: seq, start time [s], mode, duration [s] and its end points."""
        return {
            "seq": self.seq,
            "t": self.t,
            "mode": self.mode,
            "duration": self.segment.duration,
            "q0": self.segment.q0.tolist(),
            "q1": list(self.cmd.q1),
        }


def run_report(em: Emulator) -> dict[str, Any]:
    """The run report of an Emulator: scene, sessions, segments applied and refused, frames and wire
    statistics, faults, the V-cut verdict with the environment's tolerances, energy and torques."""
    pk = em.pick
    err = em.pose_errors()
    return {
        "scene_seed": em.cfg.scene_seed,
        "mix": em.pick.mix,
        "vision": em.cfg.vision,
        "occlusion_bucket": em.scene.occlusion.bucket,
        "occlusion": float(em.scene.occlusion.value),
        "config": jsonable(asdict(em.cfg)),
        "sim_time": em.sim_time,
        "lag_max_s": em.lag_max,
        "sessions": em.events["handshake"],
        "segments": {
            "applied": em.applied_count,
            "rejected": int(sum(em.rejected.values())),
            "rejected_by_reason": dict(em.rejected),
        },
        "frames": dict(em._reader.stats),
        "wire": dict(em._wire.stats),
        "baud": em._wire.baud(),
        "telemetry_sent": em.telemetry_sent,
        "events": dict(em.events),
        "faults": {"active": p.fault_names(em.faults), "seen": dict(em.faults_seen)},
        "internal_errors": list(em.internal_errors),
        "camera_frames": em.camera.frame if em.camera is not None else None,  # a living twin's, since reset
        "target": {
            "reached": em.at_target(),
            "final_errors": err,
            "tolerances": tolerances(pk),
            "reached_at": em.reached_at,
            "success": em.success(pk.max_steps * pk.control_dt),
            "contact": em.first_contact_at is not None,
            "first_contact_at": em.first_contact_at,
            "hard_contact_at": em.hard_contact_at,
            "unseen_contact_at": em.unseen_contact_at,
            "true_target": target_to_dict(em.true_target),
            "camera_target": target_to_dict(em.camera_target),
        },
        "final_q": em.ctrl.q.tolist(),
        "energy_j": float(em.energy.sum()),
        "peak_torque": em.peak_torque.tolist(),
        "error": repr(em.error) if em.error is not None else None,
    }
