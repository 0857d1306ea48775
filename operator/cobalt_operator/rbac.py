"""Every Kubernetes API verb the operator uses, in one place.

The chart's Role is checked against this table (tests/chart), and the operator tests check that
every request the running operator sends to the API maps onto a row of it, so the Role stays
least-privilege and complete as the code changes.
"""

from __future__ import annotations

GROUP = "cobalt.dev"
VERSION = "v1alpha1"
PLURAL = "teleoppools"
KIND = "TeleopPool"

# (apiGroup, resource) -> verbs. Namespaced only: the operator watches its own namespace.
RULES: dict[tuple[str, str], frozenset[str]] = {
    # kopf: list+watch the pools; patch for its finalizer and progress annotations.
    (GROUP, PLURAL): frozenset({"list", "watch", "patch"}),
    # kopf writes the timer's status through the status subresource.
    (GROUP, f"{PLURAL}/status"): frozenset({"patch"}),
    # one worker Deployment per pool: read, create/adopt, scale, clean up on pool deletion.
    ("apps", "deployments"): frozenset({"get", "create", "patch", "delete"}),
    # find the pool's worker pods by label; mark them (deletion cost, not-evictable while busy);
    # retire busy ones out of a changing Deployment, and delete those once empty.
    ("", "pods"): frozenset({"list", "patch", "delete"}),
    # kopf posts a Kubernetes event per scale decision.
    ("", "events"): frozenset({"create"}),
}

# The chart's pre-delete hook (cobalt_operator.uninstall): find the release's pools, delete them,
# and watch them go. Nothing else.
UNINSTALL_RULES: dict[tuple[str, str], frozenset[str]] = {
    (GROUP, PLURAL): frozenset({"list", "delete"}),
}
