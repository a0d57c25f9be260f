"""Publishers whose QoS cannot match a subscription: the incompatible-QoS events of the sample
subscriptions, kept until data arrive again, as problems for ``/diagnostics``."""
from __future__ import annotations

from typing import Mapping

from rclpy.qos import QoSPolicyKind

__all__ = ['IncompatibleQos']


class IncompatibleQos:
    """Incompatible-QoS events per channel: ``(events, policy, last receipt at the event)``."""

    def __init__(self):
        self._events: dict = {}

    def record(self, channel: str, status, last_rx) -> None:
        """The subscription's incompatible-QoS event ``status`` (rclpy's event status)."""
        try:
            policy = QoSPolicyKind(status.last_policy_kind).name.lower()
        except ValueError:
            policy = str(status.last_policy_kind)
        self._events[channel] = (status.total_count, policy, last_rx)

    def problems(self, last_rx: Mapping, subscriptions: Mapping) -> list:
        """One ``('qos', message)`` per topic with an incompatible publisher and no data
        since its event; ``subscriptions``: the subscription of each channel."""
        out = []
        for ch, (n, policy, rx) in self._events.items():
            if last_rx.get(ch) == rx:
                asked = subscriptions[ch].qos_profile.reliability.name.lower()
                out.append(('qos', f'{ch}: {n} publisher(s) offer an incompatible {policy} '
                            f"(this node requests {asked}; set the parameter 'reliability' or "
                            'qos_overrides)'))
        return out
