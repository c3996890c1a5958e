"""Offline tools around the service: converters of real data sets into tlogs the replay reads."""
