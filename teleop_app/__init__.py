"""DexGen Teleop application: the `dexgen` CLI, the Zenoh bus and the nodes that wire controller, retarget and web."""
