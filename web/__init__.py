"""The Viser operator console: scene, ghost hands, GUI panels and plots."""
