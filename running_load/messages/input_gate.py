"""The checks that admit one sensor_msgs/Imu message to the detector (no ROS import).

Written once for the ``stance_detector`` node and for the offline reprocessing, so that a bag
reprocessed gives the stances the node gave live:

* a zero header stamp means "unset" (a driver that never stamped): refused, ``zero_stamp``;
* ``linear_acceleration_covariance[0] = -1`` means "no linear acceleration in this message"
  (REP-145): refused, ``covariance_not_reported``;
* the orientation is used only with ``use_orientation`` and a reported covariance
  (``orientation_covariance[0] != -1``);
* the angular velocity labels the feet when it is reported (``angular_velocity_covariance[0] != -1``);
* units (m/s^2 per REP-145, or g) are judged by the detector over its warm-up, not per message
  (``accel_units``; a stream in g is converted or refused and counted there).

A refused message still counts as received by the detector (``samples_received``), so that the
detector's counters add up to what arrived.
"""

from __future__ import annotations

from running_load.segmentation import StanceDetector

#: a covariance's first element when the quantity is not reported (REP-145)
NOT_REPORTED = -1.0
#: why a message is refused, as the counters name it (``rejected_<reason>``)
REJECTION_REASONS: tuple[str, ...] = ("zero_stamp", "covariance_not_reported")


class ImuGate:
    """Admits Imu messages to one detector and counts the refused ones by reason.

    Attributes:
        detector: the detector the admitted samples go to (its ``use_orientation`` is read at
            each message, so a parameter change applies at once).
        rejected: refused messages by reason (:data:`REJECTION_REASONS`).
    """

    def __init__(self, detector: StanceDetector) -> None:
        self.detector = detector
        self.rejected: dict[str, int] = dict.fromkeys(REJECTION_REASONS, 0)

    def admit(self, stamp_ns: int, accel_cov0: float) -> bool:
        """Whether a message with this header stamp and ``linear_acceleration_covariance[0]`` goes on."""
        if stamp_ns == 0:
            reason = "zero_stamp"
        elif accel_cov0 == NOT_REPORTED:
            reason = "covariance_not_reported"
        else:
            return True
        self.rejected[reason] += 1
        self.detector.counters.samples_received += 1
        return False

    def uses_orientation(self, orientation_cov0: float) -> bool:
        """Whether the message's orientation is handed to the detector."""
        return self.detector.settings.use_orientation and orientation_cov0 != NOT_REPORTED

    def uses_gyro(self, gyro_cov0: float) -> bool:
        """Whether the message's angular velocity is handed to the detector (for the foot labels)."""
        return gyro_cov0 != NOT_REPORTED

    def counters(self) -> dict[str, int]:
        """Return the refusals by counter name: ``rejected_zero_stamp``, ..."""
        return {f"rejected_{k}": v for k, v in self.rejected.items()}


__all__ = ["NOT_REPORTED", "REJECTION_REASONS", "ImuGate"]
