"""The laboratory a bench belongs to, as its certificates name it (ISO/IEC 17025 §7.8.2.1 b:
the name and address of the laboratory; k: who authorises the report): one small YAML file
per site, ``$VALVEBENCH_SITE`` or ``site.yaml`` in the working folder. A run records what
it says (``run.json``'s ``laboratory``), so a certificate printed later states the
laboratory as it was when the valve was tested.

.. code-block:: yaml

    site: 1
    laboratory:
      name: Hydraulik-Prüflabor Nord
      address: Werkstraße 4, 24103 Kiel
      accreditation: DAkkS D-PL-12345-01     # optional
    authorised_by: {name: Dr. A. Lovelace, function: Head of laboratory}
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from core.sensors import short_text
from core.yamlspec import Key, check_mapping, load, raise_if

#: the file's keys
SITE_KEYS = {
    "site": Key(int, True),
    "laboratory": Key(dict, True),
    "authorised_by": Key(dict, False),
}
LABORATORY_KEYS = {
    "name": Key(str, True, (short_text,)),
    "address": Key(str, False, (short_text,)),
    "accreditation": Key(str, False, (short_text,)),
}
AUTHORISED_KEYS = {
    "name": Key(str, True, (short_text,)),
    "function": Key(str, False, (short_text,)),
}


def site_path() -> Path | None:
    """``$VALVEBENCH_SITE``, else ``./site.yaml`` where it exists, else None."""
    given = os.environ.get("VALVEBENCH_SITE")
    if given:
        return Path(given)
    here = Path("site.yaml")
    return here if here.is_file() else None


def load_site(path: str | Path | None = None) -> dict[str, Any]:
    """The site's laboratory and authorisation as a run records them (empty without a site
    file); SpecError with file, line and key for a file that is not one."""
    path = path or site_path()
    if path is None:
        return {}
    doc = load(path)
    problems = check_mapping(doc, (), doc.data, SITE_KEYS)
    if not problems:
        problems += check_mapping(doc, ("laboratory",), doc.data["laboratory"], LABORATORY_KEYS)
        if "authorised_by" in doc.data:
            problems += check_mapping(
                doc, ("authorised_by",), doc.data["authorised_by"], AUTHORISED_KEYS
            )
        if doc.data["site"] != 1:
            problems.append(doc.problem(("site",), f"version {doc.data['site']}: expected 1"))
    raise_if(problems)
    return {
        "laboratory": dict(doc.data["laboratory"]),
        **(
            {"authorised_by": dict(doc.data["authorised_by"])}
            if "authorised_by" in doc.data
            else {}
        ),
        "site_file": str(path),
    }
