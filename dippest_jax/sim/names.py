"""The names ``dippest eval-sim`` accepts (light: the command line reads them to build its
parser without importing the simulation)."""

METHODS = ("dippest", "dipper_only", "line", "oracle", "dwa")
# the scene presets of mjx_env.scene.PRESETS: static / dynamic x low / medium / high density
SETTINGS = (
    "static_low",
    "static_medium",
    "static_high",
    "dynamic_low",
    "dynamic_medium",
    "dynamic_high",
)
ABLATIONS = ("roi_variance", "view", "size")
WORLDS = ("kinematic", "legged")
VIEWS = ("robot_eye", "human_eye", "top_down")
