"""What a SocketCAN controller's error frames say (linux/can/error.h), as a state.

The kernel reports its CAN controller's trouble as error frames (CAN_ERR_FLAG) to every raw
socket whose error filter takes them (python-can's socketcan sets it): the class in the
frame's id, the controller's status in byte 1. A loose connector or a missing terminator
shows as error-warning, then error-passive, then bus-off: the controller sends nothing and
hears nothing until it restarts (by itself after `restart-ms`, else by hand), which the
kernel reports as CAN_ERR_RESTARTED. On the host-local `udp_multicast` bus none of this
exists: there is no controller.
"""

from __future__ import annotations

from dataclasses import dataclass

CAN_ERR_TX_TIMEOUT = 0x001
CAN_ERR_LOSTARB = 0x002
CAN_ERR_CRTL = 0x004
CAN_ERR_PROT = 0x008
CAN_ERR_TRX = 0x010
CAN_ERR_ACK = 0x020
CAN_ERR_BUSOFF = 0x040
CAN_ERR_BUSERROR = 0x080
CAN_ERR_RESTARTED = 0x100
CAN_ERR_MASK = 0x1FFFFFFF

CAN_ERR_CRTL_RX_WARNING = 0x04
CAN_ERR_CRTL_TX_WARNING = 0x08
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20
CAN_ERR_CRTL_ACTIVE = 0x40


@dataclass
class ControllerState:
    """The controller as its error frames left it; `take` says each change once."""

    bus_off: bool = False
    passive: bool = False
    warning: bool = False
    error_frames: int = 0
    bus_offs: int = 0
    restarts: int = 0

    def take(self, can_id: int, data: bytes) -> tuple[str, str] | None:
        """One error frame (its id's class bits, its data); what changed (level, words), or None."""
        self.error_frames += 1
        cls = can_id & CAN_ERR_MASK
        ctrl = data[1] if len(data) > 1 else 0
        if cls & CAN_ERR_BUSOFF:
            if self.bus_off:
                return None
            self.bus_off, self.bus_offs = True, self.bus_offs + 1
            return ("error", "bus-off: the controller sends and hears nothing until it restarts")
        if cls & CAN_ERR_RESTARTED:
            self.restarts += 1
            self.bus_off = self.passive = self.warning = False
            return ("info", "restarted: the controller is back on the bus (error-active)")
        if cls & CAN_ERR_CRTL:
            if ctrl & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE) and not self.passive:
                self.passive = self.warning = True
                return ("warning", "error-passive: the bus has errors (wiring, termination, another bit rate)")
            if ctrl & (CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING) and not self.warning:
                self.warning = True
                return ("warning", "error-warning: the bus has errors")
            if ctrl & CAN_ERR_CRTL_ACTIVE and (self.passive or self.warning):
                self.passive = self.warning = False
                return ("info", "error-active again")
        return None

    def heard(self) -> None:
        """A frame from another node arrived: the controller is on the bus again (a restart whose
        error frame was lost, or was never sent)."""
        self.bus_off = False
