"""A stand-in for ``tf2_msgs`` (not installable here): ``msg.TFMessage`` only."""
