"""Intra-process delivery between a hexapod's driver and its pose-command node when both run in
one process (a bringup, a sector of the surface), as rclcpp's intra-process communication does
for C++ nodes; rclpy has none.

Two links per hexapod namespace, each made whichever node comes first:
* "joint_states": the driver still publishes them on DDS for every other subscriber (the
  recorder, RViz, `ros2 topic echo`); its pose-command node takes them from the driver's hand.
* "leg_cmd": the pose-command node still publishes its leg commands on DDS for observers; the
  driver takes them from its hand and does not subscribe the topic while linked. The commands
  of one control step reach the driver as one batch (`Consumer.flush`): one core call and one
  write per bus, where one per hexapod cost ~1.5 ms each (81 masters: more than the 10 Hz period). The local
  pose-command node then owns the hexapod's leg commands, as a ros2_control controller claims
  a joint: another node's leg_cmd does not reach this driver meanwhile (docs/driver.md).
Measured: taking and deserialising a JointState in rclpy costs ~250 us of the executor's thread,
and a sector of 81 masters at 10 Hz receives 810 of each a second. In separate processes
(`ros2 launch`, `ros2 run`) nothing links and the topics carry everything as always.

A consumer registered before its producer drops its DDS subscription when the producer arrives,
and takes one again when the producer goes (a driver cleaned up in a bringup).
"""
from __future__ import annotations

import threading
from collections.abc import Callable

JOINT_STATES, LEG_CMD = "joint_states", "leg_cmd"

_lock = threading.Lock()
_consumers: dict[tuple, Consumer] = {}
_producers: dict[tuple, object] = {}


class Consumer:
    """What the receiving node registers for one hexapod namespace and link kind."""

    def __init__(self, deliver: Callable, on_link: Callable[[], None], on_unlink: Callable[[], None],
                 flush: Callable[[], object | None] | None = None) -> None:
        self.deliver = deliver  # deliver(msg), on the producer's executor thread
        self.on_link = on_link  # the DDS subscription is no longer needed
        self.on_unlink = on_unlink  # take the DDS subscription again
        # flush(): the producer has delivered all it had for now (one control step); a consumer
        # that batches its work (a bus driver: one write per bus, not one per hexapod) does it now,
        # and may say where its time went (driver.backend.CommandTimes, for a late step's record;
        # else None)
        self.flush = flush


def _key(kind: str, context, namespace: str) -> tuple:
    return kind, id(context), namespace.rstrip("/") or "/"


def consume(kind: str, context, namespace: str, consumer: Consumer) -> bool:
    """Register `consumer`; True if a local producer already exists (then linked at once)."""
    key = _key(kind, context, namespace)
    with _lock:
        _consumers[key] = consumer
        linked = key in _producers
    if linked:
        consumer.on_link()
    return linked


def withdraw(kind: str, context, namespace: str, consumer: Consumer) -> None:
    key = _key(kind, context, namespace)
    with _lock:
        if _consumers.get(key) is consumer:
            del _consumers[key]


def produce(kind: str, context, namespace: str, producer: object) -> None:
    """A local node now produces `kind` for `namespace` (deliver through `consumer_of`)."""
    key = _key(kind, context, namespace)
    with _lock:
        _producers[key] = producer
        consumer = _consumers.get(key)
    if consumer is not None:
        consumer.on_link()


def retire(kind: str, context, namespace: str, producer: object) -> None:
    key = _key(kind, context, namespace)
    with _lock:
        if _producers.get(key) is not producer:
            return
        del _producers[key]
        consumer = _consumers.get(key)
    if consumer is not None:
        consumer.on_unlink()


def producer_of(kind: str, context, namespace: str) -> object | None:
    """The local producer of `kind` for `namespace`, None when it runs elsewhere (or nowhere)."""
    with _lock:
        return _producers.get(_key(kind, context, namespace))


def consumer_of(kind: str, context, namespace: str) -> Consumer | None:
    with _lock:
        return _consumers.get(_key(kind, context, namespace))
