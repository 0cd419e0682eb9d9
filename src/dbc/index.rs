//! One-pass indexes over a DBC: where each message, signal and attribute assignment stands in
//! the text (so errors name the line), the raw IDs as written (can-dbc masks or truncates IDs
//! that do not fit), and hash lookups for the parsed file's attributes, value tables and value
//! types. can-dbc's own lookups scan a list per call; called per message and signal they make
//! loading quadratic in the file's size (10 000 messages took 10 s).

use std::collections::hash_map::Entry;
use std::collections::{HashMap, HashSet};

use can_dbc::{
    AttributeDefinition, AttributeValue, AttributeValueType, MessageId, SignalExtendedValueType,
    ValDescription, ValueDescription,
};

/// Where things are defined in the text, found in one pass.
#[derive(Default)]
pub(super) struct LineIndex {
    /// Raw `BO_` ID → 1-based line (the first definition).
    pub messages: HashMap<u64, usize>,
    /// Raw `BO_` ID → line of its second definition (a duplicate ID is reported there).
    pub repeated_messages: HashMap<u64, usize>,
    /// (raw `BO_` ID, signal name) → line.
    pub signals: HashMap<(u64, String), usize>,
    /// (raw `BO_` ID, signal name) → line of its second definition.
    pub repeated_signals: HashMap<(u64, String), usize>,
    /// (attribute name, raw `BO_` ID) → line of its `BA_ "name" BO_ id value;`.
    pub message_attributes: HashMap<(String, u64), usize>,
    /// Attribute name → line of its `BA_DEF_DEF_`.
    pub defaults: HashMap<String, usize>,
    /// The first `BO_` whose ID as written cannot be a CAN ID: (line, name, raw ID).
    pub bad_id: Option<(usize, String, u64)>,
}

/// Bit 31 of a DBC ID marks an extended (29-bit) identifier.
const EXTENDED_FLAG: u64 = 1 << 31;

impl LineIndex {
    pub fn of(text: &str) -> Self {
        let mut ix = LineIndex::default();
        let mut current: Option<u64> = None;
        // Inside a string that spans lines (a CM_ comment): such a line is text, not a statement.
        let mut in_string = false;
        for (i, l) in text.lines().enumerate() {
            let line = i + 1;
            let continues_string = in_string;
            // A `//` line outside a string is a comment: no statement, no quotes, and the
            // message block it sits in goes on.
            if !continues_string && l.trim_start().starts_with("//") {
                continue;
            }
            in_string ^= unescaped_quotes(l) % 2 == 1;
            if continues_string {
                continue;
            }
            let l = l.trim_start();
            if let Some(rest) = keyword(l, "BO_") {
                let mut words = rest.split_whitespace();
                current = words.next().and_then(|id| id.parse().ok());
                let name = words.next().unwrap_or("").trim_end_matches(':');
                if let Some(id) = current {
                    match ix.messages.entry(id) {
                        Entry::Occupied(_) => {
                            ix.repeated_messages.entry(id).or_insert(line);
                        }
                        Entry::Vacant(v) => {
                            v.insert(line);
                        }
                    }
                    // CANdb++'s pseudo message for unassigned signals has ID 0xC0000000.
                    if ix.bad_id.is_none() && name != "VECTOR__INDEPENDENT_SIG_MSG" {
                        let fits = if id & EXTENDED_FLAG != 0 {
                            id & !EXTENDED_FLAG <= 0x1FFF_FFFF
                        } else {
                            id <= 0x7FF
                        };
                        if !fits {
                            ix.bad_id = Some((line, name.to_string(), id));
                        }
                    }
                }
            } else if let (Some(rest), Some(id)) = (keyword(l, "SG_"), current) {
                if let Some(name) = rest.trim_start().split([' ', ':']).next() {
                    let key = (id, name.to_string());
                    match ix.signals.entry(key) {
                        Entry::Occupied(e) => {
                            ix.repeated_signals.entry(e.key().clone()).or_insert(line);
                        }
                        Entry::Vacant(e) => {
                            e.insert(line);
                        }
                    }
                }
            } else if !l.is_empty() && keyword(l, "SG_").is_none() {
                current = None;
                if let Some(rest) = keyword(l, "BA_DEF_DEF_") {
                    if let Some(name) = quoted(rest) {
                        ix.defaults.entry(name.to_string()).or_insert(line);
                    }
                } else if let Some(rest) = keyword(l, "BA_") {
                    if let Some(name) = quoted(rest) {
                        let after = rest.trim_start().get(name.len() + 2..).unwrap_or("");
                        if let Some(id) = keyword(after.trim_start(), "BO_")
                            .and_then(|r| r.split_whitespace().next())
                            .and_then(|id| id.parse().ok())
                        {
                            ix.message_attributes
                                .entry((name.to_string(), id))
                                .or_insert(line);
                        }
                    }
                }
            }
        }
        ix
    }
}

/// `l` without the keyword `kw` and the whitespace (spaces or tabs) after it.
fn keyword<'a>(l: &'a str, kw: &str) -> Option<&'a str> {
    let rest = l.strip_prefix(kw)?;
    rest.starts_with([' ', '\t']).then(|| rest.trim_start())
}

/// Double quotes in a line that are not escaped (`\"` is a quote inside a string).
fn unescaped_quotes(l: &str) -> usize {
    let b = l.as_bytes();
    (0..b.len())
        .filter(|&i| b[i] == b'"' && (i == 0 || b[i - 1] != b'\\'))
        .count()
}

/// The text between the first pair of double quotes at the start of `s`.
fn quoted(s: &str) -> Option<&str> {
    let s = s.trim_start().strip_prefix('"')?;
    s.split('"').next()
}

/// Hash lookups over a parsed DBC, with can-dbc's semantics (the first assignment wins, a
/// missing one falls back to `BA_DEF_DEF_`).
pub(super) struct Lookups<'a> {
    message_attributes: HashMap<(MessageId, &'a str), &'a AttributeValue>,
    signal_attributes: HashMap<(MessageId, &'a str, &'a str), &'a AttributeValue>,
    defaults: HashMap<&'a str, &'a AttributeValue>,
    values: HashMap<(MessageId, &'a str), &'a [ValDescription]>,
    value_types: HashMap<(MessageId, &'a str), &'a SignalExtendedValueType>,
    extended_mux: HashSet<MessageId>,
    mul_vals: HashMap<(MessageId, &'a str), &'a can_dbc::ExtendedMultiplex>,
    enums: HashMap<&'a str, &'a [String]>,
    definitions: HashMap<&'a str, &'a AttributeValueType>,
}

impl<'a> Lookups<'a> {
    pub fn of(dbc: &'a can_dbc::Dbc) -> Self {
        let mut l = Lookups {
            message_attributes: HashMap::new(),
            signal_attributes: HashMap::new(),
            defaults: HashMap::new(),
            values: HashMap::new(),
            value_types: HashMap::new(),
            extended_mux: dbc
                .extended_multiplex
                .iter()
                .map(|x| x.message_id)
                .collect(),
            mul_vals: HashMap::new(),
            enums: HashMap::new(),
            definitions: HashMap::new(),
        };
        for a in &dbc.attribute_values_message {
            l.message_attributes
                .entry((a.message_id, a.name.as_str()))
                .or_insert(&a.value);
        }
        for a in &dbc.attribute_values_signal {
            l.signal_attributes
                .entry((a.message_id, a.signal_name.as_str(), a.name.as_str()))
                .or_insert(&a.value);
        }
        for d in &dbc.attribute_defaults {
            l.defaults.entry(d.name.as_str()).or_insert(&d.value);
        }
        for v in &dbc.value_descriptions {
            if let ValueDescription::Signal {
                message_id,
                name,
                value_descriptions,
            } = v
            {
                l.values
                    .entry((*message_id, name.as_str()))
                    .or_insert(value_descriptions.as_slice());
            }
        }
        for t in &dbc.signal_extended_value_type_list {
            l.value_types
                .entry((t.message_id, t.signal_name.as_str()))
                .or_insert(&t.signal_extended_value_type);
        }
        for x in &dbc.extended_multiplex {
            l.mul_vals
                .entry((x.message_id, x.signal_name.as_str()))
                .or_insert(x);
        }
        for d in &dbc.attribute_definitions {
            if let AttributeDefinition::Message(n, t) | AttributeDefinition::Signal(n, t) = d {
                l.definitions.entry(n.as_str()).or_insert(t);
                if let AttributeValueType::Enum(labels) = t {
                    l.enums.entry(n.as_str()).or_insert(labels.as_slice());
                }
            }
        }
        l
    }

    /// The message's own value of an attribute (no default).
    pub fn message_attribute(&self, id: MessageId, name: &str) -> Option<&'a AttributeValue> {
        self.message_attributes.get(&(id, name)).copied()
    }

    /// The message's value of an attribute, or the attribute's default.
    pub fn resolved_message_attribute(
        &self,
        id: MessageId,
        name: &str,
    ) -> Option<&'a AttributeValue> {
        self.message_attribute(id, name)
            .or_else(|| self.defaults.get(name).copied())
    }

    /// The signal's value of an attribute, or the attribute's default.
    pub fn resolved_signal_attribute(
        &self,
        id: MessageId,
        signal: &str,
        name: &str,
    ) -> Option<&'a AttributeValue> {
        self.signal_attributes
            .get(&(id, signal, name))
            .copied()
            .or_else(|| self.defaults.get(name).copied())
    }

    /// Whether the message's value is its own (`BA_`) rather than the default.
    pub fn is_own(&self, id: MessageId, name: &str) -> bool {
        self.message_attributes.contains_key(&(id, name))
    }

    pub fn value_descriptions(&self, id: MessageId, signal: &str) -> Option<&'a [ValDescription]> {
        self.values.get(&(id, signal)).copied()
    }

    pub fn value_type(&self, id: MessageId, signal: &str) -> Option<&'a SignalExtendedValueType> {
        self.value_types.get(&(id, signal)).copied()
    }

    pub fn is_extended_mux(&self, id: MessageId) -> bool {
        self.extended_mux.contains(&id)
    }

    /// The labels of an enum attribute.
    pub fn enum_labels(&self, name: &str) -> Option<&'a [String]> {
        self.enums.get(name).copied()
    }

    /// Whether a message's `SG_MUL_VAL_` lines only restate simple multiplexing (cantools writes
    /// them for every multiplexed message it saves): one switch, none of it multiplexed itself,
    /// and each line naming that switch with the one value of its signal's `m<v>`.
    pub fn mul_val_is_simple(&self, m: &can_dbc::Message) -> bool {
        use can_dbc::MultiplexIndicator as I;
        let switches: Vec<&str> = m
            .signals
            .iter()
            .filter(|s| s.multiplexer_indicator == I::Multiplexor)
            .map(|s| s.name.as_str())
            .collect();
        let cascaded = m.signals.iter().any(|s| {
            matches!(
                s.multiplexer_indicator,
                I::MultiplexorAndMultiplexedSignal(_)
            )
        });
        let [switch] = switches.as_slice() else {
            return false;
        };
        // (A line for a signal the message lacks is refused once the file is read.)
        !cascaded
            && m.signals.iter().all(|s| {
                let Some(x) = self.mul_val(m.id, &s.name) else {
                    return true;
                };
                let v = match s.multiplexer_indicator {
                    I::MultiplexedSignal(v) => Some(v),
                    _ => None,
                };
                x.multiplexor_signal_name == *switch
                    && matches!((v, x.mappings.as_slice()), (Some(v), [r]) if r.min_value == v && r.max_value == v)
            })
    }

    /// The `SG_MUL_VAL_` line of a signal, if any.
    pub fn mul_val(&self, id: MessageId, signal: &str) -> Option<&'a can_dbc::ExtendedMultiplex> {
        self.mul_vals.get(&(id, signal)).copied()
    }

    /// Whether an attribute is defined (`BA_DEF_`).
    pub fn is_defined(&self, name: &str) -> bool {
        self.definitions.contains_key(name)
    }

    /// Whether an attribute is defined as a whole number (`INT` or `HEX`).
    pub fn is_integer(&self, name: &str) -> bool {
        matches!(
            self.definitions.get(name),
            Some(AttributeValueType::Int(..) | AttributeValueType::Hex(..))
        )
    }
}
