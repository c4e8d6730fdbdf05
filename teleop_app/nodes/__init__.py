"""Bus-facing nodes; each wraps one library (controller, retarget, web) and talks only through teleop_app.bus."""
