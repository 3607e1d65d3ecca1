"""The DCS side over OPC UA: the client (:mod:`~agent.dcs.client`: connection and
reads), its security (:mod:`~agent.dcs.security`, :mod:`~agent.dcs.pki`), the tag map
and mode encodings (:mod:`~agent.dcs.loops`), history reads, the between-scans watch
(:mod:`~agent.dcs.watch`), and the one write gateway (:mod:`~agent.dcs.gateway`), which
only the safety kernel builds (:mod:`agent.run.kernel.plant`)."""
