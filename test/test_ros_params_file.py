"""The shipped YAML files are what rclpy's own parser reads through --ros-args --params-file."""

import pytest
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
        assert node.get_parameter("mpc.horizon.K_max").value == 16
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)


def _leaves(tree, prefix=""):
    for key, value in tree.items():
        if isinstance(value, dict):
            yield from _leaves(value, f"{prefix}{key}.")
        else:
            yield prefix + key, value


NODE_CLASSES = {
    "nmpc_controller": ("uav_landing.nodes.nmpc_controller", "NmpcControllerNode"),
    "quad_estimator": ("uav_landing.nodes.quad_estimator", "QuadEstimatorNode"),
    "platform_estimator": ("uav_landing.nodes.platform_estimator", "PlatformEstimatorNode"),
    "marker_detector": ("uav_landing.nodes.marker_detector", "MarkerDetectorNode"),
    "driver_bridge": ("uav_landing.nodes.driver_bridge", "DriverBridge"),
    "sim_plant": ("uav_landing.nodes.sim_plant", "SimPlant"),
}


@pytest.mark.parametrize("name", ["ardrone_pioneer.yaml", "estimators.yaml", "sim.yaml"])
def test_every_shipped_parameter_file_starts_every_node_it_names(name):
    """`ros2 run uav_landing <node> --ros-args --params-file config/<name>` for every node the file
    has a section for (and all of them for '/**'): the real node starts and holds the file's values."""
    import importlib

    import yaml
    from rclpy.parameter import Parameter

    path = CONFIG / name
    doc = yaml.safe_load(path.read_text())
    assert set(doc) <= {"/**", *NODE_CLASSES}, set(doc)
    targets = list(NODE_CLASSES) if "/**" in doc else list(doc)
    context = rclpy.Context()
    rclpy.init(args=["--ros-args", "--params-file", str(path)], context=context)
    try:
        for node_name in targets:
            module, cls = NODE_CLASSES[node_name]
            kind = getattr(importlib.import_module(module), cls)
            # no compiler in tests: the interpreted solvers are the same NLPs
            extra = [Parameter("mpc.solver.jit", value=False)] if node_name == "nmpc_controller" else []
            node = kind(context=context, parameter_overrides=extra)
            try:
                expected = dict(_leaves(doc.get(node_name, {}).get("ros__parameters", {})))
                expected.update({k: v for k, v in _leaves(doc.get("/**", {}).get("ros__parameters", {}))
                                 if node.has_parameter(k)})
                assert expected or node_name not in doc, f"{name} sets nothing on {node_name}"
                for key, value in expected.items():
                    if key == "mpc.solver.jit":
                        continue
                    got = node.get_parameter(key).value
                    got = list(got) if isinstance(got, (list, tuple)) or hasattr(got, "tolist") else got
                    assert got == pytest.approx(value) if not isinstance(value, str) else got == value, \
                        (node_name, key, got, value)
            finally:
                node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
