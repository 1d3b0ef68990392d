"""Words the studio's panels share."""

NONE = "(none)"
SIMULATED = "simulated"  # the Reader box's default: the offline simulator, paced by Speed
TAG_HINT = ("Click a tag in the scene to see its RSSI trace, the §5.2 window, the denoised curve, "
            "the fitted parabola and its peak.")
