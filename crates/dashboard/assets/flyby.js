// FlyBy dashboard: live regions, the study-file picker and the axis pickers. No libraries.
"use strict";
(function () {
  // Study file picker: load the chosen file into the form's text area.
  const file = document.getElementById("study-file");
  const text = document.getElementById("study-text");
  if (file && text) {
    file.addEventListener("change", function () {
      const f = file.files && file.files[0];
      if (f) { f.text().then(function (t) { text.value = t; }); }
    });
  }

  // Axis pickers re-plot on change.
  document.addEventListener("change", function (e) {
    const t = e.target;
    if (t instanceof HTMLSelectElement && t.form && t.form.id === "axes") { t.form.submit(); }
  });

  // Live pages: poll the stamp each second; when it moves, fetch the page again and swap
  // every live region (by id) for its fresh copy. No reload, so the reader keeps the place.
  const main = document.querySelector("main[data-live]");
  if (!main) { return; }
  let stamp = main.getAttribute("data-stamp");
  let busy = false;
  async function refresh() {
    const r = await fetch(window.location.href, { credentials: "same-origin", headers: { "Accept": "text/html" } });
    if (!r.ok) { return; }
    const doc = new DOMParser().parseFromString(await r.text(), "text/html");
    const fresh = doc.querySelector("main[data-live]");
    if (!fresh) { return; }
    const active = document.activeElement && document.activeElement.closest("[data-live-region]");
    for (const region of document.querySelectorAll("[data-live-region]")) {
      if (region === active) { continue; }  // do not pull a form from under the cursor
      const next = fresh.querySelector("#" + CSS.escape(region.id));
      if (next) { region.replaceWith(document.importNode(next, true)); }
    }
    stamp = fresh.getAttribute("data-stamp");
    main.setAttribute("data-stamp", stamp);
  }
  // A big study's page takes a while to render: wait at least twice as long as the last
  // refresh took before the next one, so a page never spends most of its time refreshing.
  let pause = 1000;
  async function tick() {
    if (!busy && document.visibilityState !== "hidden") {
      busy = true;
      try {
        const r = await fetch(main.getAttribute("data-live"), { credentials: "same-origin", headers: { "Accept": "application/json" } });
        if (r.ok) {
          const j = await r.json();
          if (j.stamp !== stamp) {
            const t0 = performance.now();
            await refresh();
            pause = Math.max(1000, 2 * (performance.now() - t0));
          }
        }
      } catch (_) {
        // the server is away for a moment: try again next tick
      } finally {
        busy = false;
      }
    }
    window.setTimeout(tick, pause);
  }
  window.setTimeout(tick, 1000);
})();
