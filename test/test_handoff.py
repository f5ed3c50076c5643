"""The in-process hand-off (hydro_ros.handoff): what a publisher sends reaches the readers of its
process in the same spin, keep-last, named by its sender; and the arm node obeys only its owner."""

from __future__ import annotations

from rclpy.node import Node
from sensor_msgs.msg import JointState

from hydro_ros.handoff import LoopPublisher, local_topics
from hydro_ros.node import STATE_QOS
from hydro_ros.owner import LocalOwner
from ros_helpers import ros_tester


def test_a_handed_over_message_is_read_in_the_same_spin_named_by_its_sender() -> None:
    with ros_tester() as (ctx, executor, _tester):
        plant, reader = Node("plant", context=ctx), Node("reader", context=ctx)
        executor.add_node(plant)
        executor.add_node(reader)
        got: list[tuple[bytes, str]] = []
        table = local_topics(reader)
        handed = table.read(reader, "joint_states", lambda msg, sender: got.append((msg, sender)), depth=2)
        pub = LoopPublisher(plant, plant.create_publisher(JointState, "joint_states", STATE_QOS))
        assert pub.get_subscription_count() == 1 and table.publisher_count("/joint_states") == 1
        fired: list[int] = []

        def tick() -> None:  # a callback that publishes: its message is read before the next wait
            pub.publish(b"sample")
            fired.append(len(got))

        timer = plant.create_timer(0.001, tick)
        executor.spin_until(lambda: bool(fired), timeout_sec=5.0)
        timer.cancel()
        assert got == [(b"sample", "/plant")] and fired == [0]
        # keep-last: a queue of 2 keeps the newest two of three, and counts the one pushed out
        for i in range(3):
            pub.publish(bytes([i]))
        executor.spin_once(0.0)
        assert got[1:] == [(b"\x01", "/plant"), (b"\x02", "/plant")] and handed.overflows == 1
        table.unread(handed)
        pub.publish(b"after")
        executor.spin_once(0.0)
        assert len(got) == 3 and pub.get_subscription_count() == 0
        pub.close()
        assert table.publisher_count("/joint_states") == 0


def test_the_arm_node_obeys_only_its_in_process_owner() -> None:
    owner = LocalOwner("controller")
    assert owner.admit(b"/controller") is None
    refusal = owner.admit(b"/stray")
    assert refusal is not None and "/stray" in refusal and owner.intruders == ["/stray"] and owner.refused == 1
    assert owner.admit(b"/controller") is None and owner.successions == 0
    anyone = LocalOwner("")  # empty: the first sender owns it
    assert anyone.admit(b"/ns/controller") is None and anyone.owner == "/ns/controller"
    assert anyone.admit(b"/other") is not None
