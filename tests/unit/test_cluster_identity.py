"""What a Ray node must share with the head before a job runs (sarl/cluster.py): sarl's version and a
digest of the wire schemas that follows every message model."""

from __future__ import annotations

import re

import pytest

import sarl
from sarl import cluster
from schemas import messages


def test_the_identity_is_the_version_and_a_stable_digest_of_every_message_schema():
    first = cluster.identity()
    assert first == {"version": sarl.__version__, "schemas": cluster.schema_digest()} == cluster.identity()
    assert re.fullmatch("[0-9a-f]{16}", first["schemas"]), first  # 16 hex digits of a digest


def test_the_digest_changes_when_a_message_schema_does(monkeypatch):
    before = cluster.schema_digest()
    monkeypatch.setattr(messages.TaskSpec, "model_json_schema", classmethod(lambda cls: {"changed": True}))
    assert cluster.schema_digest() != before


@pytest.mark.parametrize("address", ["headnode", "headnode:port", ":"])
def test_an_address_without_a_port_is_refused_naming_the_forms(address):
    with pytest.raises(cluster.ClusterError, match="give local, auto or HOST:PORT"):
        cluster._check_reachable(address)
