"""The MAVLink microservices of one simulated vehicle, each a small class.

``base``        the :class:`~sitl_sim.services.base.World` protocol every service talks to
``link``        framing, signing, addressing and counters (the transport, not a microservice)
``telemetry``   message ids and builders, GCS heartbeat, RSS NAMED_VALUE_FLOAT
``streams``     stream intervals: REQUEST_DATA_STREAM, SET/GET_MESSAGE_INTERVAL
``commands``    COMMAND_LONG / COMMAND_INT, SET_MODE, SET_POSITION_TARGET_*
``parameters``  PARAM_* protocol
``mission``     MISSION_* protocol
``system``      TIMESYNC, the MAVFTP refusal, STATUSTEXT

:class:`sitl_sim.endpoint.MavlinkVehicleEndpoint` composes them and dispatches by message type.
"""
