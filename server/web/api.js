// HTTP calls to this server with the signed-in token in the
// Authorization header (never in a URL).

/** An answer that was not 2xx: its status and the server's message. */
export class ApiError extends Error {
  constructor(status, message) {
    super(message);
    this.status = status;
  }
}

/** The API of this server for `token`. */
export function api(token) {
  async function call(path, init = {}) {
    const headers = { Authorization: `Bearer ${token}`, ...(init.headers || {}) };
    let res;
    try {
      res = await fetch(path, { ...init, headers });
    } catch (e) {
      throw new ApiError(0, `the server cannot be reached (${e.message})`);
    }
    if (!res.ok) {
      let message = res.statusText;
      try {
        message = (await res.json()).message || message;
      } catch {
        // Not a JSON error body: keep the status text.
      }
      throw new ApiError(res.status, message);
    }
    return res;
  }
  const b = (building) => `/v1/buildings/${encodeURIComponent(building)}`;
  return {
    me: async () => (await call("/v1/me")).json(),
    map: async (building) => {
      const res = await call(`${b(building)}/map`);
      return { version: Number(res.headers.get("x-map-version")), map: await res.json() };
    },
    fixes: async (building) => (await call(`${b(building)}/fixes`)).json(),
    versions: async (building) => (await call(`${b(building)}/maps`)).json(),
    mapVersion: async (building, v) => (await call(`${b(building)}/maps/${v}`)).json(),
    diff: async (building, from, to) => (await call(`${b(building)}/maps/${from}/diff/${to}`)).json(),
    warnings: async (building) => (await call(`${b(building)}/map/warnings`)).json(),
    coverage: async (building, floor) =>
      (await call(`${b(building)}/floors/${encodeURIComponent(floor)}/coverage`)).json(),
    plans: async (building) => (await call(`${b(building)}/plans`)).json(),
    plan: async (building, floor) =>
      (await call(`${b(building)}/floors/${encodeURIComponent(floor)}/plan`)).blob(),
  };
}
