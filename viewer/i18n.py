"""The public mode in more than one language.

Two sources of text:

- the **site's own texts** (name, description, tour, crack names) from `site.toml`,
  translated there under `[i18n.<code>]` (`fortezza.config.Translation`);
- the **viewer's fixed words** (status words, sentences around the figures, buttons),
  in the catalogue below: English is the source, each other language a table of the
  same keys. A key missing in a language falls back to English.

Each browser gets its own language: the one its `Accept-Language` header prefers
among those the site offers (viser does not expose request headers; we read the
websocket handshake's, and fall back to English when that is not possible), and a
switch in its panel to change it.
"""

from __future__ import annotations

import logging
from dataclasses import replace
from typing import Any

from fortezza.config import SiteConfig, TourStop

logger = logging.getLogger(__name__)

DEFAULT = "en"
NAMES = {"en": "English", "it": "Italiano"}
"""The languages the catalogue has, by ISO 639-1 code, in their own words."""

CATALOGUE: dict[str, dict[str, str]] = {
    "en": {
        "status.normal": "stable",
        "status.watch": "being watched",
        "status.alert": "beyond its limit",
        "status.unknown": "not measured yet",
        "plain.normal": "within its limits",
        "plain.watch": "being watched closely: it has moved more than usual",
        "plain.alert": "beyond its alert limit: the engineers have been told",
        "plain.unknown": "not measured yet",
        "crack": "Crack {id}",
        "opened": "opened {mm} mm",
        "closed": "closed {mm} mm",
        "wide": "{mm} mm wide",
        "crack.is": "**{name}** is {status}.",
        "crack.since.opened": "Since the first survey ({epoch}) it has opened by {mm} mm "
        "(a millimetre is the thickness of a bank card).",
        "crack.since.closed": "Since the first survey ({epoch}) it has closed by {mm} mm "
        "(a millimetre is the thickness of a bank card).",
        "crack.width": "It is {mm} mm wide at its widest; the limit is {limit} mm.",
        "sensor.temperature_humidity": "measures the air's temperature and humidity",
        "sensor.crackmeter": "measures how much a crack opens, to a hundredth of a millimetre",
        "sensor.tiltmeter": "measures whether the wall leans",
        "sensor.other": "records measurements",
        "sensor.text": "**Sensor {id}** {what}. Latest: {latest}.",
        "pair.plain": "Marker pair {id}: two markers glued on the wall, whose distance is "
        "measured at every survey.",
        "tour": "Guided tour",
        "tour.start": "{n} stops. Press **Next** to start.",
        "previous": "Previous",
        "next": "Next",
        "language": "Language",
        "list": "Cracks and sensors",
        "list.hint": "Click one here or in 3D for its details and history.",
        "sensor": "Sensor {id}",
        "pair": "Marker pair {id}",
        "close": "Close",
        "no_charts": "_No monitoring data for this yet: charts appear once it is measured._",
        "no_data": "No monitoring data yet: no charts to show.",
        "chart.distance": "Pair {id}: distance between markers",
        "chart.displacement": "Pair {id}: displacement since the reference epoch",
        "chart.rotation": "Pair {id}: relative rotation",
        "chart.width": "Crack {id}: width (close-ups)",
        "chart.sensor": "Sensor {id}: {name}",
        "trace.distance": "distance",
        "trace.opening": "opening",
        "trace.sliding": "sliding",
        "trace.out_of_plane": "out of plane",
        "trace.max_width": "max width",
        "trace.mean_width": "mean width",
        "limit.watch": "watch",
        "limit.alert": "alert",
        "limit.limit": "limit",
        "unit.degrees": "degrees",
        "series.temperature": "temperature",
        "series.humidity": "humidity",
        "series.opening": "opening",
        "series.tilt_x": "tilt x",
        "series.tilt_y": "tilt y",
        "notify.data": "New data",
        "notify.epoch": "New epoch",
        "notify.epoch.text": "New epoch {epoch}",
        "notify.readings": "{n} new readings",
        "notify.reading": "1 new reading",
        "notify.more": "... and {n} more",
        "page.scene": "3D model",
        "page.globe": "The model on the globe (CesiumJS, 3D Tiles)",
    },
    "it": {
        "status.normal": "stabile",
        "status.watch": "sotto osservazione",
        "status.alert": "oltre il suo limite",
        "status.unknown": "non ancora misurata",
        "plain.normal": "entro i suoi limiti",
        "plain.watch": "osservata con attenzione: si è mossa più del solito",
        "plain.alert": "oltre il suo limite di allerta: gli ingegneri sono stati avvisati",
        "plain.unknown": "non ancora misurata",
        "crack": "Lesione {id}",
        "opened": "aperta di {mm} mm",
        "closed": "chiusa di {mm} mm",
        "wide": "larga {mm} mm",
        "crack.is": "**{name}**: {status}.",
        "crack.since.opened": "Dal primo rilievo ({epoch}) si è aperta di {mm} mm "
        "(un millimetro è lo spessore di una tessera bancomat).",
        "crack.since.closed": "Dal primo rilievo ({epoch}) si è chiusa di {mm} mm "
        "(un millimetro è lo spessore di una tessera bancomat).",
        "crack.width": "Nel punto più largo misura {mm} mm; il limite è {limit} mm.",
        "sensor.temperature_humidity": "misura la temperatura e l'umidità dell'aria",
        "sensor.crackmeter": "misura quanto si apre una lesione, al centesimo di millimetro",
        "sensor.tiltmeter": "misura se il muro si inclina",
        "sensor.other": "registra misure",
        "sensor.text": "**Sensore {id}**: {what}. Ultima lettura: {latest}.",
        "pair.plain": "Coppia di marker {id}: due marker incollati sul muro, di cui si "
        "misura la distanza a ogni rilievo.",
        "tour": "Visita guidata",
        "tour.start": "{n} tappe. Premi **Avanti** per iniziare.",
        "previous": "Indietro",
        "next": "Avanti",
        "language": "Lingua",
        "list": "Lesioni e sensori",
        "list.hint": "Fai clic su uno di questi, qui o nel modello 3D, per i dettagli e la storia.",
        "sensor": "Sensore {id}",
        "pair": "Coppia di marker {id}",
        "close": "Chiudi",
        "no_charts": "_Ancora nessuna misura: i grafici compaiono dopo il primo rilievo._",
        "no_data": "Ancora nessun dato di monitoraggio: nessun grafico da mostrare.",
        "chart.distance": "Coppia {id}: distanza tra i marker",
        "chart.displacement": "Coppia {id}: spostamento dal rilievo di riferimento",
        "chart.rotation": "Coppia {id}: rotazione relativa",
        "chart.width": "Lesione {id}: ampiezza (foto ravvicinate)",
        "chart.sensor": "Sensore {id}: {name}",
        "trace.distance": "distanza",
        "trace.opening": "apertura",
        "trace.sliding": "scorrimento",
        "trace.out_of_plane": "fuori piano",
        "trace.max_width": "ampiezza massima",
        "trace.mean_width": "ampiezza media",
        "limit.watch": "attenzione",
        "limit.alert": "allerta",
        "limit.limit": "limite",
        "unit.degrees": "gradi",
        "series.temperature": "temperatura",
        "series.humidity": "umidità",
        "series.opening": "apertura",
        "series.tilt_x": "inclinazione x",
        "series.tilt_y": "inclinazione y",
        "notify.data": "Nuovi dati",
        "notify.epoch": "Nuovo rilievo",
        "notify.epoch.text": "Nuovo rilievo del {epoch}",
        "notify.readings": "{n} nuove letture",
        "notify.reading": "1 nuova lettura",
        "notify.more": "... e altri {n}",
        "page.scene": "Modello 3D",
        "page.globe": "Il modello sul globo (CesiumJS, 3D Tiles)",
    },
}


def tr(lang: str, key: str, **values: Any) -> str:
    """The catalogue's text for `key` in `lang` (else English), formatted with `values`."""
    text = CATALOGUE.get(lang, {}).get(key) or CATALOGUE[DEFAULT][key]
    return text.format(**values) if values else text


def tr_name(lang: str, key: str, default: str) -> str:
    """The catalogue's word for `key` in `lang` where the catalogue has one, else
    `default` (a sensor's own series names, e.g. "temperature": translated when known)."""
    text = CATALOGUE.get(lang, {}).get(key) or CATALOGUE[DEFAULT].get(key)
    return text if text is not None else default


def offered(cfg: SiteConfig) -> list[str]:
    """The languages a site's public mode offers: English and those `site.toml`
    translates that the catalogue also has (a site language without the fixed words
    would show half in English: left out, with a warning)."""
    langs = [DEFAULT]
    for code in cfg.i18n:
        if code in CATALOGUE and code != DEFAULT:
            langs.append(code)
        elif code not in CATALOGUE:
            logger.warning(
                "site.toml: [i18n.%s]: the viewer has no %r words (only %s); not offered",
                code, code, ", ".join(CATALOGUE),
            )  # fmt: skip
    return langs


def pick(accept_language: str | None, available: list[str]) -> str:
    """The language of `available` that an `Accept-Language` header prefers
    (`it-IT,it;q=0.9,en;q=0.8` → `it`); the first of `available` when none matches."""
    ranked: list[tuple[float, int, str]] = []
    for k, part in enumerate((accept_language or "").split(",")):
        tag, _, params = part.strip().partition(";")
        q = 1.0
        if params.strip().startswith("q="):
            try:
                q = float(params.strip()[2:])
            except ValueError:
                q = 0.0
        code = tag.strip().split("-")[0].lower()
        if code:
            ranked.append((-q, k, code))
    for _, _, code in sorted(ranked):
        if code in available:
            return code
    return available[0]


def accept_language(server: Any, client_id: int) -> str | None:
    """The `Accept-Language` header of a client's websocket handshake, or None.

    viser 1.1 keeps the connection (the `websockets` `ServerConnection`, whose
    `request.headers` are the handshake's) in a private map; when that changes, this
    returns None and the browser starts in English (the switch still works)."""
    try:
        conn = server._websock_server._live_connections[client_id]
        return conn.request.headers.get("Accept-Language")
    except (AttributeError, KeyError, TypeError):
        logger.debug("client %d: no Accept-Language from viser", client_id)
        return None


def translated(cfg: SiteConfig, lang: str) -> SiteConfig:
    """`cfg` with its public texts in `lang` where `[i18n.<lang>]` gives them."""
    t = cfg.i18n.get(lang)
    if t is None:
        return cfg
    site = replace(
        cfg.site,
        name=t.name or cfg.site.name,
        description=t.description if t.description is not None else cfg.site.description,
    )
    tour = tuple(
        replace(stop, title=t.tour[i].title, text=t.tour[i].text) if i < len(t.tour) else stop
        for i, stop in enumerate(cfg.tour)
    )
    cracks = tuple(replace(c, name=t.cracks[c.id]) if c.id in t.cracks else c for c in cfg.cracks)
    return replace(cfg, site=site, tour=tour, cracks=cracks)


def tour_stops(cfg: SiteConfig, lang: str) -> tuple[TourStop, ...]:
    return translated(cfg, lang).tour
