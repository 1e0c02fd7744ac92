"""Reports a person would rather look at than read: figures (:mod:`.figures`), the Markdown/HTML
document (:mod:`.document`), a local-link checker (:mod:`.links`) and a headless-browser screenshot
(:mod:`.browser`). Everything is written atomically and the HTML is self-contained: images are files
beside it under ``figures/``, linked relatively, with no external CSS, JS or fonts.
"""

from dipe.report.document import Figure, Report, Section, Table, write_report
from dipe.report.links import broken_links, local_references

__all__ = ["Figure", "Report", "Section", "Table", "broken_links", "local_references", "write_report"]
