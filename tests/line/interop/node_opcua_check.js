// Interoperability check with an independent OPC UA stack (node-opcua's client).
// Usage: NODE_PATH=<dir with node_modules> node node_opcua_check.js <endpoint> <user> <password> <recipe>
// Connects with Basic256Sha256 + SignAndEncrypt and a user name/password, browses the
// OPC 40100-1 instance VisionSystem, reads the state, subscribes to the MachineVision
// ResultReadyEventType on it, selects a recipe, starts a job with the spec's StartSingleJob
// arguments and prints one JSON line with what it saw.
const {
  OPCUAClient, MessageSecurityMode, SecurityPolicy, UserTokenType, AttributeIds,
  DataType, TimestampsToReturn, constructEventFilter, ClientMonitoredItem, NodeId,
} = require("node-opcua-client");

const [endpoint, userName, password, recipe] = process.argv.slice(2);
const NS_URI = "urn:lfinspect:station";
const MV_URI = "http://opcfoundation.org/UA/MachineVision";

async function main() {
  const client = OPCUAClient.create({
    applicationName: "lfinspect-interop-node-opcua",
    applicationUri: "urn:lfinspect:tests:node-opcua-client",
    securityMode: MessageSecurityMode.SignAndEncrypt,
    securityPolicy: SecurityPolicy.Basic256Sha256,
    endpointMustExist: false,
    connectionStrategy: { maxRetry: 0 },
  });
  const out = { ok: false };
  const timer = setTimeout(() => { console.log(JSON.stringify({ ...out, error: "timeout" })); process.exit(3); }, 60000);
  try {
    await client.connect(endpoint);
    const session = await client.createSession({ type: UserTokenType.UserName, userName, password });
    const nsArray = (await session.read({ nodeId: "i=2255", attributeId: AttributeIds.Value })).value.value;
    const ns = nsArray.indexOf(NS_URI);
    const mv = nsArray.indexOf(MV_URI);
    const id = (s) => `ns=${ns};s=${s}`;
    const browse = await session.browse(id("VisionSystem"));
    out.children = browse.references.map((r) => r.browseName.name).sort();
    out.currentState = (await session.read({ nodeId: id("VisionSystem.VisionStateMachine.CurrentState"), attributeId: AttributeIds.Value })).value.value.text;
    out.stationState = (await session.read({ nodeId: id("VisionSystem.Station.StationState"), attributeId: AttributeIds.Value })).value.value;

    // The event type's node id, by browse path from BaseEventType (i=2041).
    const types = await session.browse("i=2041");
    const rt = types.references.find((r) => r.browseName.name === "ResultReadyEventType");
    const sub = await session.createSubscription2({ requestedPublishingInterval: 50, publishingEnabled: true,
      requestedLifetimeCount: 1000, requestedMaxKeepAliveCount: 10 });
    const fields = ["EventType", `${mv}:ResultId`, `${mv}:PartId`, `${mv}:ResultContent`];
    out.eventTypeFound = Boolean(rt);
    const filter = constructEventFilter(fields);
    const item = ClientMonitoredItem.create(sub, { nodeId: id("VisionSystem"), attributeId: AttributeIds.EventNotifier },
      { samplingInterval: 0, queueSize: 10, filter, discardOldest: true }, TimestampsToReturn.Neither);
    const event = new Promise((resolve) => item.on("changed", (values) => resolve(values.map((v) => v.value))));
    await new Promise((r) => setTimeout(r, 300));

    const select = await session.call({ objectId: id("VisionSystem.Station"), methodId: id("VisionSystem.Station.SelectRecipe"),
      inputArguments: [{ dataType: DataType.String, value: recipe }] });
    out.select = select.statusCode.name;
    const start = await session.call({ objectId: id("VisionSystem.VisionStateMachine.AutomaticModeStateMachine"),
      methodId: id("VisionSystem.VisionStateMachine.AutomaticModeStateMachine.StartSingleJob"),
      // MeasId, PartId, RecipeId, ProductId as plain Strings (the server takes them for the
      // spec's id structures), Parameters empty.
      inputArguments: [{ dataType: DataType.String, value: "" }, { dataType: DataType.String, value: "node-part-1" },
        { dataType: DataType.String, value: "" }, { dataType: DataType.String, value: "" },
        { dataType: DataType.ExtensionObject, arrayType: 1, value: [] }] });
    out.start = start.statusCode.name;
    const jid = start.outputArguments.length ? start.outputArguments[0].value : null;
    out.jobId = jid && jid.id !== undefined ? jid.id : jid;
    const ev = await event;
    const pairs = {};
    for (const v of ev[3] || []) { const kv = v.value || v; if (kv && kv.key) pairs[kv.key.name] = kv.value.value; }
    const idOf = (x) => (x && x.id !== undefined ? x.id : x);
    out.event = { eventType: String(ev[0]), resultId: idOf(ev[1]), partId: idOf(ev[2]), verdict: pairs.Verdict,
      defectCount: pairs.DefectCount };
    out.ok = out.event.resultId === out.jobId;
    await sub.terminate();
    await session.close();
    await client.disconnect();
  } catch (err) {
    out.error = String(err && err.message ? err.message : err);
  }
  clearTimeout(timer);
  console.log(JSON.stringify(out));
  process.exit(out.ok ? 0 : 1);
}
main();
