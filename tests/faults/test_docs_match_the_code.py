"""A client written from docs/bus.md alone must work (issue 16, item 15): its port table is the topology's, its
schema table lists exactly each schema's fields, and it documents every field and contacts key the robot sends."""
from __future__ import annotations

import re

import pytest

from node_process import REPO
from teleop_app.benchmarks.faults.docs_match import doc_table
from teleop_app.bus import SCHEMAS, Bus, find_free_base_port
from teleop_app.topology import NODE_TABLE, TopologyConfig

BUS_MD = (REPO / "docs" / "bus.md").read_text()


def _table_rows(first_header: str) -> list[list[str]]:
    return doc_table(BUS_MD, first_header)  # the parser the faults bench reads the docs with


def test_port_table_is_the_topology():
    rows = _table_rows("node")
    assert [r[0] for r in rows] == list(NODE_TABLE)
    topo = TopologyConfig()
    for node, listens, dials in rows:
        cfg = topo.bus_for(node)
        assert cfg.listen == [f"tcp/{listens}"], node
        documented = [] if dials == "—" else [int(p) for p in dials.split(",")]
        assert [int(e.rsplit(":", 1)[1]) for e in cfg.connect] == documented, node


@pytest.mark.parametrize("schema_name", sorted(SCHEMAS))
def test_schema_table_lists_each_schemas_fields(schema_name):
    rows = {re.match(r"`(\w+)`", r[0]).group(1): r[1] for r in _table_rows("schema (topic)")}
    documented = set(re.findall(r"`(\w+)`", rows[schema_name]))
    schema = SCHEMAS[schema_name]
    assert documented == {f.name for f in schema.fields}
    optional = {m for m in re.findall(r"`(\w+)`\?", rows[schema_name])}
    assert optional == {f.name for f in schema.fields if not f.required}


def test_every_robot_state_field_and_contacts_key_is_documented():
    from teleop_app.nodes.robot import RobotNode, RobotNodeConfig

    bus = Bus(TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE))).bus_for("robot"), node="robot")
    try:
        state = RobotNode(RobotNodeConfig(), bus).tick()
    finally:
        bus.close()
    row = {re.match(r"`(\w+)`", r[0]).group(1): r[1] for r in _table_rows("schema (topic)")}["robot_state"]
    assert set(state) - {"schema", "v"} <= set(re.findall(r"`(\w+)`", row))
    contacts_doc = {re.match(r"`(\w+)`", r[0]).group(1) for r in _table_rows("key")}
    assert set(state["contacts"]) == contacts_doc
