"""Which node a logical tag names: the tag map's NodeId when it is written in full, else
a string identifier in the server's namespace (the ``TAG.PARAM`` convention)."""

from __future__ import annotations

from collections.abc import Mapping

from asyncua import ua

__all__ = ["EXPLICIT_NODE_ID", "node_id", "node_identity"]

#: How a tag map writes a NodeId in full (its namespace index, or ns=0): taken as it is.
#: Any other mapping, and a tag not in the map, is a string identifier in the server's
#: namespace (``namespace_uri``).
EXPLICIT_NODE_ID = ("ns=", "i=", "s=")


def node_identity(tag: str, node_ids: Mapping[str, str], namespace_uri: str) -> str:
    """Which node a logical tag names, as :meth:`DcsClient.node` resolves it, written as
    an (expanded) NodeId string: the tag map's NodeId when it is written in full, else
    ``nsu=NAMESPACE;s=ID``. Two plans that call one node by different logical tags get
    the same string (the same lease, the same "did not finish its return")."""
    given = node_ids.get(tag)
    if given is not None and given.startswith(EXPLICIT_NODE_ID):
        return given
    return f"nsu={namespace_uri};s={given or tag}"


def node_id(tag: str, node_ids: Mapping[str, str], ns: int) -> ua.NodeId:
    """The NodeId of a logical tag (``TAG.PARAM`` by default) on a server whose index of
    the tags' namespace is ``ns``, as :func:`node_identity` names it."""
    given = node_ids.get(tag)
    if given is not None and given.startswith(EXPLICIT_NODE_ID):
        return ua.NodeId.from_string(given)
    return ua.NodeId(given or tag, ns)
