"""Writer history of the sample topics (issue 14, item 4): ``pwl_sim_node``'s ``depth`` (0 = one
second of messages, as before) and ``pwl_bag play --depth`` set the publishers' keep-last depth.
(A writer's history depth is not part of DDS discovery: it is read from the node itself.)"""
import pytest

from pwl_identifier.cli.bag import main as bag_main
from pwl_sim.params import SimulationError, settings_from_parameters

from ros_helpers import ROOT, free_domain_id
from test_bag_format import write_bag


def test_depth_defaults_to_five_seconds_and_is_checked():
    assert settings_from_parameters({'rate_hz': 1000.0, 'samples_per_message': 10}).qos_depth \
        == 500
    assert settings_from_parameters({'depth': 5000}).qos_depth == 5000
    with pytest.raises(SimulationError, match="'depth'"):
        settings_from_parameters({'depth': -1})
    with pytest.raises(SimulationError, match="'depth'"):
        settings_from_parameters({'depth': 2.5})


@pytest.mark.ros
@pytest.mark.parametrize('depth, expect', [(0, 500), (3000, 3000)])
def test_the_sample_publishers_have_that_depth(depth, expect):
    import rclpy

    from pwl_sim.sim_node import SimNode
    with free_domain_id() as dom:
        rclpy.init(args=['--ros-args', '--params-file', str(ROOT / 'config/sdof_paper.yaml'),
                         '-p', f'depth:={depth}', '-p', 'duration:=0.0'], domain_id=dom)
        try:
            node = SimNode()
            try:
                got = {t: p.qos_profile.depth for t, p in node._pubs.items()}
            finally:
                node.destroy_node()
        finally:
            rclpy.try_shutdown()
    assert got == dict.fromkeys(('acceleration', 'velocity', 'displacement', 'force'), expect)


@pytest.mark.ros
def test_pwl_bag_play_depth_reaches_every_publisher(tmp_path, monkeypatch):
    import rclpy

    from pwl_identifier.ros import play
    write_bag(tmp_path / 'b.mcap', n=50)
    got = {}

    class Probe(play.BagPlayerNode):
        def play(self):
            got.update({t: p.qos_profile.depth for t, p in self._pubs.items()})

    monkeypatch.setattr(play, 'BagPlayerNode', Probe)
    with free_domain_id() as dom:
        monkeypatch.setenv('ROS_DOMAIN_ID', str(dom))
        monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        assert bag_main(['play', str(tmp_path / 'b.mcap'), '--depth', '7']) == 0
        assert rclpy.ok() is False
    assert got and set(got.values()) == {7}, got


def test_pwl_bag_play_rejects_a_bad_depth(tmp_path, capsys):
    write_bag(tmp_path / 'b.mcap', n=50)
    assert bag_main(['play', str(tmp_path / 'b.mcap'), '--depth', '0']) == 2
    assert '--depth must be in 1..1000000' in capsys.readouterr().err
