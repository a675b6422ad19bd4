"""The operator: sigma computation from body-frame commands, scripts, CLI and teleop."""
