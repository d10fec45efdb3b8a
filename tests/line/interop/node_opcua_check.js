// Interoperability check with an independent OPC UA stack (node-opcua's client).
// Usage: NODE_PATH=<dir with node_modules> node node_opcua_check.js <endpoint> <user> <password> <recipe>
// Connects with Basic256Sha256 + SignAndEncrypt and a user name/password, browses
// VisionSystem, reads the state, subscribes to ResultReadyEventType on VisionSystem,
// selects a recipe, starts a job and prints one JSON line with what it saw.
const {
  OPCUAClient, MessageSecurityMode, SecurityPolicy, UserTokenType, AttributeIds,
  DataType, TimestampsToReturn, constructEventFilter, ClientMonitoredItem, NodeId,
} = require("node-opcua-client");

const [endpoint, userName, password, recipe] = process.argv.slice(2);
const NS_URI = "urn:lfinspect:station";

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
    const id = (s) => `ns=${ns};s=${s}`;
    const browse = await session.browse(id("VisionSystem"));
    out.children = browse.references.map((r) => r.browseName.name).sort();
    out.currentState = (await session.read({ nodeId: id("VisionSystem.VisionStateMachine.CurrentState"), attributeId: AttributeIds.Value })).value.value;
    out.stationState = (await session.read({ nodeId: id("VisionSystem.VisionStateMachine.StationState"), attributeId: AttributeIds.Value })).value.value;

    // The event type's node id, by browse path from BaseEventType (i=2041).
    const types = await session.browse("i=2041");
    const rt = types.references.find((r) => r.browseName.name === "ResultReadyEventType");
    const sub = await session.createSubscription2({ requestedPublishingInterval: 50, publishingEnabled: true,
      requestedLifetimeCount: 1000, requestedMaxKeepAliveCount: 10 });
    const fields = ["EventType", `${ns}:ResultId`, `${ns}:PartId`, `${ns}:Verdict`, `${ns}:DefectCount`];
    out.eventTypeFound = Boolean(rt);
    const filter = constructEventFilter(fields);
    const item = ClientMonitoredItem.create(sub, { nodeId: id("VisionSystem"), attributeId: AttributeIds.EventNotifier },
      { samplingInterval: 0, queueSize: 10, filter, discardOldest: true }, TimestampsToReturn.Neither);
    const event = new Promise((resolve) => item.on("changed", (values) => resolve(values.map((v) => v.value))));
    await new Promise((r) => setTimeout(r, 300));

    const select = await session.call({ objectId: id("VisionSystem.RecipeManagement"), methodId: id("VisionSystem.RecipeManagement.SelectRecipe"),
      inputArguments: [{ dataType: DataType.String, value: recipe }] });
    out.select = select.statusCode.name;
    const start = await session.call({ objectId: id("VisionSystem.VisionStateMachine"), methodId: id("VisionSystem.VisionStateMachine.StartSingleJob"),
      inputArguments: [{ dataType: DataType.String, value: "" }, { dataType: DataType.String, value: "node-part-1" }, { dataType: DataType.String, value: "" }] });
    out.start = start.statusCode.name;
    out.jobId = start.outputArguments.length ? start.outputArguments[0].value : null;
    const ev = await event;
    out.event = { eventType: String(ev[0]), resultId: ev[1], partId: ev[2], verdict: ev[3], defectCount: ev[4] };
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
