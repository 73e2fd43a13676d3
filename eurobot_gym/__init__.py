"""eurobot_gym: the Eurobot 2026 table, its physics world and the mission environment."""
