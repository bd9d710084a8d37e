"""The public mode in English and Italian: site.toml's [i18n.it] texts and the viewer's
catalogue, chosen by the browser's Accept-Language and by the language switch."""

from __future__ import annotations

import shutil

import pytest

from fortezza.errors import UserError
from fortezza.site import SiteFolder
from tests.viewer.conftest import wait_for
from viewer import i18n

IT = """
[i18n.it]
name = "Bastione di prova"
description = "Un muro della fortezza di prova, lesionato nel mezzo."

[[i18n.it.tour]]
title = "Il bastione"
text = "Tutto il muro, visto dal fossato."

[i18n.it.cracks]
C1 = "Lesione principale"
"""


@pytest.fixture()
def it_site(viewer_site, tmp_path) -> SiteFolder:
    dst = tmp_path / "site"
    shutil.copytree(viewer_site.root, dst)
    with open(dst / "site.toml", "a", encoding="utf-8") as f:
        f.write(IT)
    return SiteFolder(dst)


def test_browser_language_is_picked_by_its_preferences():
    assert i18n.pick("it-IT,it;q=0.9,en-US;q=0.8,en;q=0.7", ["en", "it"]) == "it"
    assert i18n.pick("en-GB,it;q=0.5", ["en", "it"]) == "en"
    assert i18n.pick("fr-FR,fr;q=0.9,it;q=0.4", ["en", "it"]) == "it"
    assert i18n.pick("fr, de;q=0.5", ["en", "it"]) == "en"  # none offered: the first
    assert i18n.pick(None, ["en", "it"]) == "en"
    assert i18n.pick("it;q=0.2,en;q=0.9", ["en", "it"]) == "en"


def test_italian_texts_from_site_toml_and_the_catalogue(it_site):
    from viewer import describe
    from viewer.data import load_site_data

    d = load_site_data(it_site)
    assert describe.public_crack_label(d, "C1") == "Main crack · opened 1.2 mm · beyond its limit"
    assert (
        describe.public_crack_label(d, "C1", "it")
        == "Lesione principale · aperta di 1.2 mm · oltre il suo limite"
    )
    text = describe.plain_crack_text(d, "C2", "it")  # C2 has no Italian name: its own
    assert text.startswith("**Hairline crack**: osservata con attenzione")
    assert "Nel punto più largo misura 0.26 mm; il limite è 0.30 mm." in text
    assert "misura la temperatura" in describe.plain_sensor_text(d, "TH1", "it")
    cfg = i18n.translated(d.cfg, "it")
    assert cfg.site.name == "Bastione di prova"
    assert [s.title for s in cfg.tour] == ["Il bastione", "The main crack"]  # 2nd untranslated
    assert cfg.tour[0].position == d.cfg.tour[0].position
    # every key of the catalogue has its Italian (a missing one would show in English)
    assert set(i18n.CATALOGUE["it"]) == set(i18n.CATALOGUE["en"])


def test_charts_notifications_and_the_static_export_in_italian(it_site, tmp_path):
    from viewer import describe
    from viewer.data import load_site_data
    from viewer.export import export_static
    from viewer.live import Change

    d = load_site_data(it_site)

    def titles(figs):
        return [f.layout.title.text for f in figs]

    def traces(figs):
        return {t.name for f in figs for t in f.data if t.showlegend is not False}

    pair = d.crack_pairs("C1")[0]
    assert titles(describe.crack_charts(d, "C1", None, "it"))[0] == (
        f"Coppia {pair}: spostamento dal rilievo di riferimento"
    )
    assert {"apertura", "scorrimento", "fuori piano"} <= traces(
        describe.crack_charts(d, "C1", None, "it")
    )
    it_sensor = describe.sensor_charts(d, "TH1", None, "it")
    assert titles(it_sensor) == ["Sensore TH1: temperatura", "Sensore TH1: umidità"]
    # the engineers' (and the default) charts stay in English
    assert titles(describe.sensor_charts(d, "TH1", None)) == [
        "Sensor TH1: temperature",
        "Sensor TH1: humidity",
    ]
    assert "opening" in traces(describe.crack_charts(d, "C1", None))
    # a live notification's lines for the public
    note = describe.public_change_text(
        d, Change(kind="sensor", id="TH1", text="x", new_readings=3), "it"
    )
    assert note is not None and note.startswith("Sensore TH1 · 3 nuove letture · ")
    assert describe.public_change_text(
        d, Change(kind="epoch", id="2026-10-15", text="x"), "it"
    ) == ("Nuovo rilievo del 2026-10-15")
    assert describe.public_change_text(d, Change(kind="crack", id="C1", text="x"), "it") == (
        describe.public_crack_label(d, "C1", "it")
    )
    assert describe.public_change_text(d, Change(kind="pair", id=pair, text="x"), "it") is None
    # the static export: one page per language, linked both ways, each with its scene
    res = export_static(it_site, tmp_path / "out")
    assert res.languages == ["en", "it"]
    en = (tmp_path / "out" / "index.html").read_text(encoding="utf-8")
    it = (tmp_path / "out" / "index.it.html").read_text(encoding="utf-8")
    assert '<html lang="it">' in it and '<html lang="en">' in en
    assert 'href="index.html"' in it and 'href="index.it.html"' in en
    assert "Bastione di prova" in it and "Visita guidata" in it and "Il bastione" in it
    assert "Nel punto più largo misura 0.26 mm" in it and "Sensore TH1: temperatura" in it
    assert "Guided tour" not in it and "Visita guidata" not in en
    assert "scene.it.viser" in it and "scene.it.viser" not in en
    scene_it = (tmp_path / "out" / "viewer" / "scene.it.viser").read_bytes()
    scene_en = (tmp_path / "out" / "viewer" / "scene.viser").read_bytes()
    assert scene_it != scene_en  # the crack labels differ


@pytest.mark.parametrize(
    ("extra", "match"),
    [
        ('\n[i18n.italian]\nname = "x"\n', "i18n.italian: expected a two-letter language code"),
        ('\n[i18n.it.cracks]\nC9 = "x"\n', "i18n.it.cracks: no crack with id 'C9'"),
        (
            "\n[i18n.it]\n" + '[[i18n.it.tour]]\ntitle = "a"\n' * 3,
            "i18n.it.tour: 3 stops, but \\[\\[tour\\]\\] has 2",
        ),
    ],
)
def test_bad_translations_are_refused(viewer_site, tmp_path, extra, match):
    dst = tmp_path / "s"
    shutil.copytree(viewer_site.root, dst)
    with open(dst / "site.toml", "a", encoding="utf-8") as f:
        f.write(extra)
    with pytest.raises(UserError, match=match):
        SiteFolder(dst).load_config()


def test_italian_browser_then_the_switch_to_english(it_site, chromium):
    from viewer.app import start

    app = start(it_site, port=0, mode="public")
    try:
        before = set(app.server.get_clients())
        page = chromium.new_page()
        page.set_extra_http_headers({"Accept-Language": "it-IT,it;q=0.9,en;q=0.5"})
        page.goto(app.url)
        page.wait_for_selector("canvas", timeout=30_000)
        client = wait_for(
            lambda: next((c for i, c in app.server.get_clients().items() if i not in before), None),
            what="the browser's connection",
        )
        assert app.public is not None
        wait_for(lambda: app.public.lang.get(client.client_id) == "it", what="Italian chosen")
        page.get_by_text("Bastione di prova").first.wait_for(timeout=20_000)
        page.get_by_text("Visita guidata").first.wait_for(timeout=10_000)
        assert page.get_by_text("Guided tour").count() == 0
        # the crack's 3D label, for this browser only
        handles = app.public._handles[client.client_id]
        assert any(getattr(h, "text", "").startswith("Lesione principale") for h in handles)
        assert app.cracks["C1"].handles["label"].text.startswith("Main crack")  # shared: English
        # new figures (the live refresh) reach the client-side label in its language
        label = app.public._labels[client.client_id]["C1"]
        label.text = "stale"
        app.public.refresh(app.data)
        assert label.text.startswith("Lesione principale · aperta di 1.2 mm")
        # the list of cracks and sensors, its panel's texts and charts, in Italian
        page.get_by_text("Lesioni e sensori").first.wait_for(timeout=10_000)
        assert page.get_by_text("Cracks and sensors").count() == 0
        page.get_by_role("button", name="Sensore TH1").first.click()
        page.get_by_text("misura la temperatura").first.wait_for(timeout=20_000)
        page.get_by_role("button", name="Chiudi").first.wait_for(timeout=10_000)
        wait_for(lambda: app.panels.selections.get(client.client_id) is not None, what="panel")
        # a live notification, in the browser's language
        from viewer.live import Change

        app.notify(
            [Change(kind="sensor", id="TH1", text="Sensor TH1: 3 new readings", new_readings=3)]
        )
        page.get_by_text("Nuovi dati").first.wait_for(timeout=20_000)
        page.get_by_text("3 nuove letture", exact=False).first.wait_for(timeout=10_000)
        page.get_by_role("button", name="Avanti").click()
        page.get_by_text("Il bastione").first.wait_for(timeout=10_000)
        # the switch: English for this browser
        app.public.set_language(client, "en")
        page.get_by_text("Guided tour").first.wait_for(timeout=10_000)
        page.get_by_text("The bastion").first.wait_for(timeout=10_000)
        assert page.get_by_text("Visita guidata").count() == 0
        page.close()
    finally:
        app.stop()
