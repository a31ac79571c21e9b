// Glue that runs the prebuilt Foxglove Studio app (@foxglove/studio-base 1.48, a UMD bundle whose
// exports land on `self`) in a page: an in-memory layout store seeded with the layout served at
// /layout.json, an in-memory app configuration, and the remote-file and WebSocket data sources.
// The app itself picks the data source and layout from the URL (?ds=...&ds.url=...&layoutId=fleet).
/* global React, ReactDOM */
(async () => {
  const studio = self;
  const layouts = new Map();
  const stored = (ns) => {
    if (!layouts.has(ns)) layouts.set(ns, new Map());
    return layouts.get(ns);
  };
  const seed = await fetch("/layout.json").then((r) => (r.ok ? r.json() : undefined));
  const layoutStorage = {
    async list(ns) {
      const map = stored(ns);
      if (seed && !map.has("fleet")) {
        map.set("fleet", {
          id: "fleet", name: "fleet", permission: "CREATOR_WRITE",
          baseline: { data: seed, savedAt: new Date(0).toISOString() }, working: undefined, syncInfo: undefined,
        });
      }
      return [...map.values()];
    },
    async get(ns, id) { await this.list(ns); return stored(ns).get(id); },
    async put(ns, layout) { stored(ns).set(layout.id, layout); return layout; },
    async delete(ns, id) { stored(ns).delete(id); },
    async importLayouts() {},
  };
  const values = new Map();
  const listeners = new Map();
  const appConfiguration = {
    get: (key) => values.get(key),
    async set(key, value) { values.set(key, value); for (const cb of listeners.get(key) ?? []) cb(value); },
    addChangeListener(key, cb) { if (!listeners.has(key)) listeners.set(key, new Set()); listeners.get(key).add(cb); },
    removeChangeListener(key, cb) { listeners.get(key)?.delete(cb); },
  };
  await studio.initI18n();
  const dataSources = [new studio.RemoteDataSourceFactory(), new studio.FoxgloveWebSocketDataSourceFactory()];
  const app = React.createElement(studio.App, {
    deepLinks: [window.location.href], dataSources, appConfiguration, layoutStorage,
    extensionLoaders: [], enableGlobalCss: true, enableLaunchPreferenceScreen: false,
  });
  ReactDOM.render(app, document.getElementById("root"));
  console.debug("viewer glue: app rendered");
})().catch((err) => console.error("viewer glue failed:", err));
