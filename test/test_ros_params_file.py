"""The shipped YAML files are what rclpy's own parser reads through --ros-args --params-file."""

import rclpy
from rclpy.node import Node

from uav_landing.params import iter_params, ModelParams, load_model_params

from conftest import CONFIG


def test_rclpy_reads_the_same_values_as_the_schema():
    path = CONFIG / "ardrone_pioneer.yaml"
    context = rclpy.Context()
    rclpy.init(args=["--ros-args", "--params-file", str(path)], context=context)
    try:
        node = Node("nmpc_controller", context=context, automatically_declare_parameters_from_overrides=True)
        expected = load_model_params(path)
        for info in iter_params(ModelParams, "model."):
            value = expected
            for part in info.name.split(".")[1:]:
                value = getattr(value, part)
            got = node.get_parameter(info.name).value
            got = tuple(got) if info.type is tuple else got
            assert got == value, info.name
        assert node.get_parameter("mpc.horizon.K_max").value == 10
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
