"""Launch the applefit pipeline (full ROS 2 installs with the `launch` package):

    ros2 launch nodes/launch/applefit.launch.py bag:=run.mcap            # bag -> estimator -> receiver
    ros2 launch nodes/launch/applefit.launch.py bag:='' masks:=model     # live RealSense topics

Run it from the applefit checkout (or with applefit installed in the Python ROS uses). The
nodes are plain rclpy modules started with ``python -m``, so no colcon build is needed; build
``applefit_msgs`` with colcon to get ``~/apples`` (AppleArray) as well.
"""

from pathlib import Path

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PythonExpression

ROOT = Path(__file__).resolve().parents[2]
PARAMS = str(ROOT / "config" / "ros.yaml")


def _node(module: str, *extra: object, condition: object = None) -> ExecuteProcess:
    return ExecuteProcess(cmd=["python3", "-m", module, "--ros-args", "--params-file", LaunchConfiguration("params"),
                               *extra], cwd=str(ROOT), output="screen", condition=condition)


def generate_launch_description() -> LaunchDescription:
    bag = LaunchConfiguration("bag")
    return LaunchDescription([
        DeclareLaunchArgument("params", default_value=PARAMS, description="ROS parameter file of the nodes"),
        DeclareLaunchArgument("bag", default_value="", description="bag to play; empty = live camera topics"),
        DeclareLaunchArgument("rate", default_value="1.0", description="bag playback speed factor"),
        DeclareLaunchArgument("masks", default_value="model", description="model | gt (synthetic bags)"),
        DeclareLaunchArgument("csv", default_value="apple_data.csv", description="receiver CSV path"),
        _node("nodes.bag_player", "-p", ["bag:=", bag], "-p", ["rate:=", LaunchConfiguration("rate")],
              condition=IfCondition(PythonExpression(["'", bag, "' != ''"]))),
        _node("nodes.apple_estimator", "-p", ["masks:=", LaunchConfiguration("masks")]),
        _node("nodes.apple_receiver", "-p", ["csv_path:=", LaunchConfiguration("csv")]),
    ])
