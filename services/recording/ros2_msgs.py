"""The ROS 2 message definitions a recording uses, as the `ros2msg` text an MCAP schema carries: the type's
own fields, then each type it uses after a line of `=` and `MSG: package/msg/Type` (the layout rosbag2
writes). They are ROS 2 Humble's: a TurtleBot 2 runs Humble or later, whose readers accept them
(docs/recordings.md). `builtin_interfaces` (Time, Duration) are known to every reader and not repeated.
"""

from __future__ import annotations

SEPARATOR = "=" * 80

# one definition per type, its fields only (constants included where the type declares them)
FIELDS: dict[str, str] = {
    "std_msgs/msg/Header": "builtin_interfaces/Time stamp\nstring frame_id",
    "std_msgs/msg/ColorRGBA": "float32 r\nfloat32 g\nfloat32 b\nfloat32 a",
    "std_msgs/msg/Float64": "float64 data",
    "std_msgs/msg/String": "string data",
    "geometry_msgs/msg/Vector3": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/msg/Point": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/msg/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1",
    "geometry_msgs/msg/Pose": "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation",
    "geometry_msgs/msg/PoseWithCovariance": "geometry_msgs/Pose pose\nfloat64[36] covariance",
    "geometry_msgs/msg/Twist": "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular",
    "geometry_msgs/msg/TwistWithCovariance": "geometry_msgs/Twist twist\nfloat64[36] covariance",
    "geometry_msgs/msg/Transform": "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation",
    "geometry_msgs/msg/TransformStamped": "std_msgs/Header header\nstring child_frame_id\n"
    "geometry_msgs/Transform transform",
    "nav_msgs/msg/Odometry": "std_msgs/Header header\nstring child_frame_id\n"
    "geometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist",
    "tf2_msgs/msg/TFMessage": "geometry_msgs/TransformStamped[] transforms",
    "sensor_msgs/msg/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data",
    "visualization_msgs/msg/UVCoordinate": "float32 u\nfloat32 v",
    "visualization_msgs/msg/MeshFile": "string filename\nuint8[] data",
    "visualization_msgs/msg/Marker": "\n".join(
        (
            "int32 ARROW=0",
            "int32 CUBE=1",
            "int32 SPHERE=2",
            "int32 CYLINDER=3",
            "int32 LINE_STRIP=4",
            "int32 LINE_LIST=5",
            "int32 CUBE_LIST=6",
            "int32 SPHERE_LIST=7",
            "int32 POINTS=8",
            "int32 TEXT_VIEW_FACING=9",
            "int32 MESH_RESOURCE=10",
            "int32 TRIANGLE_LIST=11",
            "int32 ADD=0",
            "int32 MODIFY=0",
            "int32 DELETE=2",
            "int32 DELETEALL=3",
            "std_msgs/Header header",
            "string ns",
            "int32 id",
            "int32 type",
            "int32 action",
            "geometry_msgs/Pose pose",
            "geometry_msgs/Vector3 scale",
            "std_msgs/ColorRGBA color",
            "builtin_interfaces/Duration lifetime",
            "bool frame_locked",
            "geometry_msgs/Point[] points",
            "std_msgs/ColorRGBA[] colors",
            "string texture_resource",
            "sensor_msgs/CompressedImage texture",
            "visualization_msgs/UVCoordinate[] uv_coordinates",
            "string text",
            "string mesh_resource",
            "visualization_msgs/MeshFile mesh_file",
            "bool mesh_use_embedded_materials",
        )
    ),
    "visualization_msgs/msg/MarkerArray": "visualization_msgs/Marker[] markers",
}


def _uses(datatype: str) -> list[str]:
    """The message types `datatype`'s fields name, in full (package/msg/Type), builtin_interfaces left out."""
    used = []
    for line in FIELDS[datatype].splitlines():
        kind = line.split()[0].split("[")[0]
        if "/" in kind and not kind.startswith("builtin_interfaces/"):
            package, name = kind.split("/")
            used.append(f"{package}/msg/{name}")
    return used


def definition(datatype: str) -> str:
    """The concatenated definition of `datatype` (for example "nav_msgs/msg/Odometry") and every type it
    uses, each once, depth first. KeyError for a type this module does not define."""
    order: list[str] = []

    def visit(t: str) -> None:
        for used in _uses(t):
            if used not in order:
                order.append(used)
                visit(used)

    visit(datatype)
    parts = [FIELDS[datatype]] + [f"{SEPARATOR}\nMSG: {t}\n{FIELDS[t]}" for t in order]
    return "\n".join(parts) + "\n"


DATATYPES: tuple[str, ...] = (
    "geometry_msgs/msg/Twist",
    "nav_msgs/msg/Odometry",
    "tf2_msgs/msg/TFMessage",
    "visualization_msgs/msg/MarkerArray",
    "std_msgs/msg/Float64",
    "std_msgs/msg/String",
)
