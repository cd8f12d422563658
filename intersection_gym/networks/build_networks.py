"""Developer tool: regenerate the SUMO networks shipped as package data.

The runtime needs only the generated ``*.net.xml`` files (``libsumo`` has no ``netconvert``), so they are
committed next to this script. Regenerate them after changing the geometry below with SUMO's ``netconvert``
on the PATH (``pip install eclipse-sumo`` provides it)::

    python -m intersection_gym.networks.build_networks

The network is a four-arm cross with the junction at the origin, arms of ``ARM_LENGTH`` metres, one lane each
way and right-hand traffic. Edge ids are ``<arm>_in`` (towards the junction) and ``<arm>_out`` (away from it),
arms named ``north``, ``east``, ``south``, ``west``. In the ``priority`` network the east-west road is the major
road, so an ego approaching from the south must yield to it.
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from pathlib import Path

ARM_LENGTH = 100.0
SPEED_LIMIT = 13.89  # m/s, 50 km/h
ARMS = {"north": (0.0, ARM_LENGTH), "east": (ARM_LENGTH, 0.0), "south": (0.0, -ARM_LENGTH), "west": (-ARM_LENGTH, 0.0)}
MAJOR_ARMS = ("east", "west")
JUNCTION_TYPES = ("priority", "right_before_left", "allway_stop")
NETWORK_DIR = Path(__file__).resolve().parent


def _nodes_xml(junction_type: str) -> str:
    rows = [f'  <node id="centre" x="0" y="0" type="{junction_type}"/>']
    rows += [f'  <node id="{arm}" x="{x}" y="{y}" type="dead_end"/>' for arm, (x, y) in ARMS.items()]
    return "<nodes>\n" + "\n".join(rows) + "\n</nodes>\n"


def _edges_xml(junction_type: str) -> str:
    rows = []
    for arm in ARMS:
        priority = 2 if (junction_type == "priority" and arm in MAJOR_ARMS) else 1
        common = f'numLanes="1" speed="{SPEED_LIMIT}" priority="{priority}"'
        rows.append(f'  <edge id="{arm}_in" from="{arm}" to="centre" {common}/>')
        rows.append(f'  <edge id="{arm}_out" from="centre" to="{arm}" {common}/>')
    return "<edges>\n" + "\n".join(rows) + "\n</edges>\n"


def build(junction_type: str, out_dir: Path = NETWORK_DIR) -> Path:
    """Write ``intersection_<junction_type>.net.xml`` into ``out_dir`` and return its path."""
    netconvert = shutil.which("netconvert")
    if netconvert is None:
        raise RuntimeError("netconvert not found on PATH; `pip install eclipse-sumo` provides it")
    target = out_dir / f"intersection_{junction_type}.net.xml"
    with tempfile.TemporaryDirectory() as tmp:
        nodes, edges = Path(tmp, "n.nod.xml"), Path(tmp, "e.edg.xml")
        nodes.write_text(_nodes_xml(junction_type))
        edges.write_text(_edges_xml(junction_type))
        partial = Path(tmp, target.name)
        subprocess.run(
            [netconvert, "--node-files", str(nodes), "--edge-files", str(edges), "--output-file", str(partial),
             "--offset.disable-normalization", "true", "--no-turnarounds", "true", "--lefthand", "false",
             "--output.street-names", "false", "--junctions.corner-detail", "5"],
            check=True,
        )
        shutil.move(partial, target)
    return target


if __name__ == "__main__":
    for junction in JUNCTION_TYPES:
        print("wrote", build(junction))
