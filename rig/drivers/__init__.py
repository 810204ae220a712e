"""Drivers: register maps and command tables (from config files) turned into devices with units."""
