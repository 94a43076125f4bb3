"""The rovshield bus: typed messages, their one codec, key expressions, zenoh sessions and the
node runner. Every node imports it; it imports no node. Import the submodules directly
(bus.messages, bus.codec, bus.keys, bus.session, bus.pubsub, bus.node): nothing heavy
(zenoh) is imported before a session is opened.
"""
