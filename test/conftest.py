"""Test-wide set-up: isolate DDS traffic before anything imports rclpy (docs/design.md section 2)."""

import os
import tempfile
from pathlib import Path

import pytest

# A domain id of our own per test run, discovery kept on this host, logs out of ~/.ros.
os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_LOG_DIR", tempfile.mkdtemp(prefix="uav_landing_roslog_"))

REPO = Path(__file__).resolve().parent.parent
CONFIG = REPO / "config"


@pytest.fixture(scope="session")
def model_params():
    from uav_landing.params import load_model_params

    return load_model_params(CONFIG / "ardrone_pioneer.yaml")


@pytest.fixture
def rng():
    import numpy as np

    return np.random.default_rng(20261214)


@pytest.fixture(scope="session")
def mpc_params():
    """The shipped controller settings, interpreted: tests never wait for a compiler."""
    import dataclasses

    from uav_landing.params import load_mpc_params

    mpc = load_mpc_params(CONFIG / "ardrone_pioneer.yaml")
    return dataclasses.replace(mpc, solver=dataclasses.replace(mpc.solver, jit=False))


@pytest.fixture
def context():
    """A ROS context of the test's own: nodes made in it are isolated and shut down after."""
    import rclpy

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.shutdown(context=ctx)


class ProbeRig:
    """What the node tests' rigs share: the node under test and a probe node on one executor.

    A subclass sets ``self.executor`` (with its nodes added) and, for :meth:`warnings`,
    collects /rosout into ``self.logs``.
    """

    def spin_until(self, condition, timeout_s=3.0):
        import time

        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.002)
            if condition():
                return True
        return False

    def set_parameter(self, probe, node_name, name, value):
        """One parameter through the standard /<node>/set_parameters service, as `ros2 param set`
        does, from the node ``probe``; returns its SetParametersResult."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        client = probe.create_client(SetParameters, f"/{node_name}/set_parameters")
        assert self.spin_until(client.service_is_ready)
        future = client.call_async(SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()]))
        assert self.spin_until(future.done, timeout_s=10.0)
        probe.destroy_client(client)
        return future.result().results[0]

    def warnings(self, text):
        from rcl_interfaces.msg import Log

        return [log.msg for log in self.logs if log.level == Log.WARN and text in log.msg]

    def close(self):
        nodes = list(self.executor.get_nodes())
        self.executor.shutdown()
        for node in nodes:
            node.destroy_node()
