// Starts Foxglove Studio's app (the UMD bundle of @foxglove/studio-base 1.48) with one layout,
// the committed one, served as layout.json beside this page; the log comes from the URL
// (`?ds=remote-file&ds.url=...&layoutId=pantograph`).
(async function () {
  const data = await (await fetch("layout.json")).json();
  const now = new Date().toISOString();
  const layouts = new Map([
    ["pantograph", {
      id: "pantograph", name: "pantograph", permission: "CREATOR_WRITE",
      baseline: { data, savedAt: now }, working: undefined, syncInfo: undefined,
    }],
  ]);
  const layoutStorage = {
    list: async () => [...layouts.values()],
    get: async (_namespace, id) => layouts.get(id),
    put: async (_namespace, layout) => { layouts.set(layout.id, layout); return layout; },
    delete: async (_namespace, id) => { layouts.delete(id); },
    importLayouts: async () => {},
    migrateUnnamespacedLayouts: async () => {},
  };
  const settings = new Map();
  const appConfiguration = {
    get: (key) => settings.get(key),
    set: async (key, value) => { settings.set(key, value); },
    addChangeListener: () => {},
    removeChangeListener: () => {},
  };
  ReactDOM.render(
    React.createElement(window.App, {
      deepLinks: [window.location.href],
      appConfiguration,
      dataSources: [new window.RemoteDataSourceFactory()],
      layoutStorage,
      extensionLoaders: [],
      enableGlobalCss: true,
      enableLaunchPreferenceScreen: false,
    }),
    document.getElementById("root"),
  );
})().catch((e) => { document.body.innerText = "could not start: " + e + "\n" + e.stack; });
