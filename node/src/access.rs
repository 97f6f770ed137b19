//! The hub's access control: who may put on which keys, as Zenoh's own `access_control` (default
//! deny) matches it, by the common name of the certificate a client presents under mutual TLS.
//! Pure: the table in, Zenoh's configuration out; the hub inserts it ([`crate::hub`]).
//!
//! Every identity may subscribe to and query the robot's keys and read everyone's liveliness;
//! each may put only on its own keys and hold only its own liveliness token. The router
//! delivers (egress) whatever a subscriber was allowed to ask for.

use hexapod_model::keys::{Keys, Process, ROOT};
use serde_json::{json, Value};

/// One identity's right to put, as key suffixes after `hexapod/<robot_id>/`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PutGrant {
    /// The certificate's common name.
    pub identity: &'static str,
    pub keys: &'static [&'static str],
}

/// Who may put on what: the README's table.
pub const PUT_GRANTS: [PutGrant; 5] = [
    PutGrant {
        identity: "planner",
        keys: &["planner/**"],
    },
    // The servo speaks on the virtual CAN buses too, where a host has no SocketCAN.
    PutGrant {
        identity: "servo",
        keys: &["servo/**", "can/**"],
    },
    PutGrant {
        identity: "perception",
        keys: &["perception/**"],
    },
    // The hardware: the camera, the IMU, the drives' side of the buses, the ground truth.
    PutGrant {
        identity: "sim",
        keys: &["sensors/**", "sim/**", "can/**"],
    },
    PutGrant {
        identity: "operator",
        keys: &["operator/**"],
    },
];

/// The identities that answer queries on their keys (the planner's status).
const QUERYABLES: [(&str, &str); 1] = [("planner", "planner/**")];

/// Every identity that gets a session: the granted ones, and the recorder, which only listens.
pub fn client_identities() -> Vec<&'static str> {
    PUT_GRANTS
        .iter()
        .map(|g| g.identity)
        .chain([Process::Recorder.name()])
        .collect()
}

fn rule(id: &str, flow: &str, messages: &[&str], key_exprs: Vec<String>) -> Value {
    json!({
        "id": id,
        "permission": "allow",
        "flows": [flow],
        "messages": messages,
        "key_exprs": key_exprs,
    })
}

/// Zenoh's `access_control` section for the hub of `keys`' robot.
pub fn access_control(keys: &Keys) -> Value {
    let robot = |suffix: &str| format!("{ROOT}/{}/{suffix}", keys.robot_id());
    let everything = vec![format!("{ROOT}/**")];
    // Zenoh's admin space (`@/<zid>/...`): every session answers for itself, the operator's
    // tools ask (`hexapod monitor --links`).
    let admin = vec!["@/**".to_string()];
    let mut rules = vec![
        rule(
            "listen",
            "ingress",
            &[
                "declare_subscriber",
                "query",
                "declare_liveliness_subscriber",
                "liveliness_query",
            ],
            everything.clone(),
        ),
        rule(
            "deliver",
            "egress",
            &[
                "put",
                "delete",
                "query",
                "reply",
                "declare_subscriber",
                "declare_queryable",
                "liveliness_token",
                "declare_liveliness_subscriber",
                "liveliness_query",
            ],
            everything,
        ),
        rule(
            "admin-answer",
            "ingress",
            &["declare_queryable", "reply"],
            admin.clone(),
        ),
        rule("admin-asked", "egress", &["query"], admin.clone()),
        rule("admin-ask", "ingress", &["query"], admin.clone()),
        rule("admin-told", "egress", &["reply"], admin),
    ];
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    for identity in client_identities() {
        subjects.push(json!({ "id": identity, "cert_common_names": [identity] }));
        let mut own = vec![
            "listen".to_string(),
            "deliver".to_string(),
            "admin-answer".to_string(),
            "admin-asked".to_string(),
        ];
        let put_id = format!("put-{identity}");
        if let Some(grant) = PUT_GRANTS.iter().find(|g| g.identity == identity) {
            rules.push(rule(
                &put_id,
                "ingress",
                &["put", "delete"],
                grant.keys.iter().map(|k| robot(k)).collect(),
            ));
            own.push(put_id);
        }
        // The liveliness token of the process of that name (the tools hold none).
        let alive_id = format!("alive-{identity}");
        rules.push(rule(
            &alive_id,
            "ingress",
            &["liveliness_token"],
            vec![robot(&format!("alive/{identity}"))],
        ));
        own.push(alive_id);
        if let Some((_, key)) = QUERYABLES.iter().find(|(who, _)| *who == identity) {
            let answer_id = format!("answer-{identity}");
            rules.push(rule(
                &answer_id,
                "ingress",
                &["declare_queryable", "reply"],
                vec![robot(key)],
            ));
            own.push(answer_id);
        }
        if identity == Process::Operator.name() {
            own.extend(["admin-ask".to_string(), "admin-told".to_string()]);
        }
        policies.push(json!({ "id": identity, "rules": own, "subjects": [identity] }));
    }
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::certs::HUB;
    use hexapod_model::keys::Topic;

    fn may_put(identity: &str, key: &str, acl: &Value) -> bool {
        let rules = acl["rules"].as_array().unwrap();
        let policy = acl["policies"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["id"] == identity);
        let Some(policy) = policy else { return false };
        policy["rules"].as_array().unwrap().iter().any(|id| {
            let rule = rules.iter().find(|r| r["id"] == *id).unwrap();
            rule["flows"] == json!(["ingress"])
                && rule["messages"].as_array().unwrap().contains(&json!("put"))
                && rule["key_exprs"].as_array().unwrap().iter().any(|k| {
                    let pattern = k.as_str().unwrap();
                    let prefix = pattern.strip_suffix("/**").unwrap();
                    key.starts_with(&format!("{prefix}/"))
                })
        })
    }

    #[test]
    fn each_topic_may_be_put_by_its_publisher_alone() {
        let keys = Keys::new("r1").unwrap();
        let acl = access_control(&keys);
        assert_eq!(acl["default_permission"], "deny");
        for topic in Topic::ALL {
            let key = keys.topic(topic);
            let allowed: Vec<&str> = client_identities()
                .into_iter()
                .filter(|who| may_put(who, &key, &acl))
                .collect();
            assert_eq!(allowed, [topic.publisher().name()], "{key}");
        }
        // Another robot's keys: nobody.
        let theirs = Keys::new("r2").unwrap().topic(Topic::StepPlan);
        assert!(client_identities()
            .into_iter()
            .all(|who| !may_put(who, &theirs, &acl)));
        // The buses: the two ends only.
        let bus = keys.virtual_can();
        let ends: Vec<&str> = client_identities()
            .into_iter()
            .filter(|who| may_put(who, &bus, &acl))
            .collect();
        assert_eq!(ends, ["servo", "sim"]);
    }

    #[test]
    fn every_identity_but_the_hub_is_a_subject_of_its_own_certificate() {
        let acl = access_control(&Keys::new("r1").unwrap());
        let mut subjects: Vec<&str> = acl["subjects"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| {
                assert_eq!(s["cert_common_names"], json!([s["id"]]));
                s["id"].as_str().unwrap()
            })
            .collect();
        subjects.sort();
        let mut issued: Vec<&str> = crate::certs::identities()
            .into_iter()
            .filter(|i| *i != HUB)
            .collect();
        issued.sort();
        assert_eq!(subjects, issued);
    }
}
