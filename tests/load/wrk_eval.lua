-- wrk_eval.lua -- wrk script for nbtfd's binary eval route (docs/LOAD.md):
-- every request POSTs one NBQ1 frame to /v1/materials/MATERIAL:eval.
--
--   build/release/bin/nbtf_load --mix eval:1000 --write-frame /tmp/q1k.nbq
--   NBQ_COUNT=1000 wrk -t2 -c8 -d20s -s tests/load/wrk_eval.lua http://127.0.0.1:8080 -- /tmp/q1k.nbq demo
--
-- The frame is read once per wrk thread and the request built once (wrk
-- reuses it). wrk counts non-2xx replies itself ("Non-2xx or 3xx
-- responses"); done() adds one JSON line with the rates and percentiles.
local queries = 0

function init(args)
   local path, material = args[1], args[2] or "demo"
   assert(path, "usage: wrk ... -s wrk_eval.lua URL -- FRAME.nbq [MATERIAL]")
   local f = assert(io.open(path, "rb"))
   local frame = f:read("*a")
   f:close()
   assert(frame:sub(1, 4) == "NBQ1", path .. " is not an NBQ1 frame")
   wrk.method = "POST"
   wrk.path = "/v1/materials/" .. material .. ":eval"
   wrk.headers["Content-Type"] = "application/octet-stream"
   wrk.body = frame
end

function done(summary, latency, requests)
   -- the frame length is not visible here: the count comes from the env
   local n = tonumber(os.getenv("NBQ_COUNT") or "0")
   local s = summary.duration / 1e6
   local errs = summary.errors.status + summary.errors.connect + summary.errors.read +
                summary.errors.write + summary.errors.timeout
   io.write(string.format(
      '{"tool":"wrk","requests":%d,"requests_per_s":%.2f,"queries_per_s":%.0f,' ..
      '"p50_ms":%.3f,"p90_ms":%.3f,"p99_ms":%.3f,"max_ms":%.3f,"errors":%d,"non_2xx":%d}\n',
      summary.requests, summary.requests / s, summary.requests * n / s,
      latency:percentile(50) / 1e3, latency:percentile(90) / 1e3, latency:percentile(99) / 1e3,
      latency.max / 1e3, errs, summary.errors.status))
end
