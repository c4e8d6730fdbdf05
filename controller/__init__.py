"""DexGen controller library: the simulated Allegro + Franka world, data, the diffusion prior and guided sampling."""
