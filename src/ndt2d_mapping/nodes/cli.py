"""``--help`` for the node executables, answered before ``rospy.init_node`` (which waits
for a master): what the node does, its parameters with their defaults, and how to run it.
"""
from __future__ import annotations

import dataclasses
import sys
import textwrap
from typing import Optional, Sequence


def wants_help(argv: Optional[Sequence[str]] = None) -> bool:
    """``-h`` or ``--help`` among the arguments (ROS remappings ``a:=b`` aside)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    return any(arg in ("-h", "--help") for arg in argv if ":=" not in arg)


def usage(name: str, doc: str, config_class=None, sections: bool = False, parameters: Sequence = (),
          whole_doc: bool = False) -> str:
    """The help text: the first paragraph of ``doc`` (all of it with ``whole_doc``), the
    private parameters (the fields of ``config_class`` with their defaults and meaning,
    and ``parameters``: (name, default, meaning) rows), and how to set them."""
    paragraphs = [p for p in (doc or "").strip().split("\n\n") if p.strip()]
    lines = ["usage: rosrun ndt2d_mapping {} [_param:=value ...] [topic:=new_topic ...]".format(name), ""]
    for paragraph in paragraphs if whole_doc else paragraphs[:1]:
        text = " ".join(paragraph.replace("``", "").split())
        lines += (["  " + text[2:]] if text.startswith("* ") else textwrap.wrap(text, 92)) + [""]
    rows = list(parameters)
    if rows or config_class is not None:
        lines.append("private parameters (~name, default: meaning):")
    if config_class is not None:
        for field in dataclasses.fields(config_class):
            spec = next(iter(field.metadata.values()), None)
            meaning = getattr(spec, "doc", "")
            unit = getattr(spec, "unit", "")
            rows.append((field.name, field.default, meaning + (" [{}]".format(unit) if unit else "")))
    for key, default, meaning in rows:
        lines += textwrap.wrap("~{} ({!r}): {}".format(key, default, meaning), 92, initial_indent="  ",
                               subsequent_indent="      ")
    if sections:
        lines += ["", textwrap.fill("and every preset key as ~section/key (~matcher/min_overlap, "
                                    "~keyframes/max_points, ...): docs/parameters.md; topics and services: "
                                    "docs/ros_interface.md", 92)]
    lines += ["", "The node needs a ROS master (roscore, or roslaunch ndt2d_mapping ...)."]
    return "\n".join(lines)


def answer_help(name: str, doc: str, config_class=None, sections: bool = False, parameters: Sequence = (),
                whole_doc: bool = False, argv: Optional[Sequence[str]] = None) -> None:
    """Print :func:`usage` and exit 0 when the command line asks for help; else return."""
    if wants_help(argv):
        print(usage(name, doc, config_class, sections, parameters, whole_doc))
        sys.exit(0)
