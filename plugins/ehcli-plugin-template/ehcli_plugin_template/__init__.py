"""A template ehcli plugin distribution: a controller and a friction model."""
