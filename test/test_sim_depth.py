"""The simulator's writer history (issue 14, item 4): ``depth`` sets the keep-last depth of the
sample publishers (0 = one second of messages, as before)."""
import pytest

from pwl_sim.params import SimulationError, settings_from_parameters

from ros_helpers import ROOT, free_domain_id


def test_depth_defaults_to_one_second_and_is_checked():
    assert settings_from_parameters({'rate_hz': 1000.0, 'samples_per_message': 10}).qos_depth \
        == 100
    assert settings_from_parameters({'depth': 5000}).qos_depth == 5000
    with pytest.raises(SimulationError, match="'depth'"):
        settings_from_parameters({'depth': -1})
    with pytest.raises(SimulationError, match="'depth'"):
        settings_from_parameters({'depth': 2.5})


@pytest.mark.ros
@pytest.mark.parametrize('depth, expect', [(0, 100), (3000, 3000)])
def test_the_sample_publishers_have_that_depth(depth, expect):
    # (a writer's history depth is not part of DDS discovery: read it from the node itself)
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
