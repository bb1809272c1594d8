from mvio.report_html import markdown_to_html


def test_tables_images_and_escaping():
    md = (
        "# Title <script>\n\nText with `a<b` and **bold** & [link](x.md).\n\n"
        "| a | b |\n|:--|--:|\n| 1 | <i>2</i> |\n\n![fig](f.png)\n\n- one\n- two\n\n"
        "```\n<raw>\n```\n"
    )
    h = markdown_to_html(md, "t")
    assert "<h1>Title &lt;script&gt;</h1>" in h
    assert "<code>a&lt;b</code>" in h and "<strong>bold</strong>" in h and "&amp;" in h
    assert '<a href="x.md">link</a>' in h
    assert "<table>" in h and "<td>&lt;i&gt;2&lt;/i&gt;</td>" in h and "<th>a</th>" in h
    assert '<img alt="fig" src="f.png">' in h
    assert "<ul><li>one</li><li>two</li></ul>" in h
    assert "<pre><code>&lt;raw&gt;</code></pre>" in h
    assert "<script>" not in h and "<i>" not in h


def test_spacer_rows_of_a_table_are_left_out():
    md = "| a | b |\n|---|---|\n| 1 | 2 |\n| | |\n|  |  |\n| 3 | 4 |\n"
    h = markdown_to_html(md)
    assert h.count("<tr>") == 3  # the header and two rows
    assert "<td></td>" not in h
