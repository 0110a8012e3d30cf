"""The report's writer (dicc.evaluation.report.render.write)."""

from dicc.evaluation.report.render import Document, Section, Table, write


def test_rewriting_a_report_removes_its_own_files_that_the_new_one_lacks(tmp_path):
    files = tmp_path / "report_files"
    files.mkdir()
    stale_files = ("table-09-old.csv", "table-09-old.tex", "rds-m7-ssd-disp.png")
    for stale in stale_files:
        (files / stale).write_text("from an earlier report")
    (files / "notes.txt").write_text("the user's")
    document = Document("t", [], [Section("s", [Table(["model", "epe"], [["sgbm", "1.0"]])])])
    write(document, tmp_path)
    kept = sorted(p.name for p in files.iterdir())
    table = document.tables()[0].name
    assert kept == sorted([f"{table}.csv", f"{table}.tex", "notes.txt"])
    assert (tmp_path / "report.md").read_text().count(f"{table}.csv") == 1


def test_a_report_without_tables_or_pictures_writes_its_pages(tmp_path):
    paths = write(Document("t", [], [Section("s", [])]), tmp_path)
    assert paths["markdown"].is_file() and paths["html"].is_file()
